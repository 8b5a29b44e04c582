"""Every policy by name, for the simulator and the real arm alike (:func:`policies.factory.make_policy`).

Above the pipelines (``baselines/``, ``learned/``) and below the harness and the command lines:
the harness and ``hardware.deploy`` both build their policies here and never import each other.
"""
