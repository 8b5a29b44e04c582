"""Learned pipelines (imitation-learned visuomotor policies)."""
