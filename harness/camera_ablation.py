"""The camera-view ablation (the paper's Fig. 7) from a pooled summary of :mod:`harness.training_seeds`.

A learned method trained on a camera subset is reported as ``<variant>@<cameras>``
(:func:`harness.methods.method_name`, e.g. ``epact-ee@wrist_up``); the same variant on both cameras
carries no suffix. This module turns the pooled methods of such a round into one row per variant and
one column per camera set: the pooled rate over states and training seeds with its Wilson interval,
each training seed's own average, and the exact McNemar test of the camera subset against both
cameras over the matched episodes (the pooled summary's ``paired`` entry of that pair).
"""

from __future__ import annotations

from collections.abc import Iterable
from pathlib import Path
from typing import Any

BOTH = "both"
COLUMN_ORDER = ("wrist_up", "wrist_down", BOTH)


def _cell(method: dict[str, Any], against_both: dict[str, Any] | None) -> dict[str, Any]:
    cell = {"avg_rate": method["avg_rate"], "pooled": method["pooled"],
            "avg_rate_by_training_seed": method["avg_rate_by_training_seed"]}
    if against_both is not None:  # the pair's first method is the both-camera one (it sorts first)
        cell["vs_both"] = {"episodes": against_both["episodes"], "only_both": against_both["only_a"],
                           "only_this": against_both["only_b"], "p_value": against_both["p_value"]}
    return cell


def camera_sets(names: Iterable[str]) -> dict[str, dict[str, str]]:
    """``{variant: {camera set: method name}}`` for every variant with a camera-subset method
    (``epact-ee@wrist_up``), with ``both`` (the unsuffixed name) where it ran too; camera sets in the
    paper's order."""
    names = list(names)
    table: dict[str, dict[str, str]] = {}
    for name in names:
        variant, sep, cameras = name.partition("@")
        if sep:
            table.setdefault(variant, {})[cameras] = name
    for variant, row in table.items():
        if variant in names:
            row[BOTH] = variant
    return {v: dict(sorted(row.items(), key=lambda kv: camera_column_key(kv[0]))) for v, row in table.items()}


def ablation_table(methods: dict[str, Any], paired: dict[str, Any]) -> dict[str, dict[str, Any]]:
    """``{variant: {camera set: cell}}`` for every variant with a camera-subset method (``{}`` if none);
    the ``both`` column is there when the variant also ran on both cameras."""
    return {variant: {cams: _cell(methods[name], None if cams == BOTH else paired.get(f"{variant} vs {name}"))
                      for cams, name in row.items()}
            for variant, row in camera_sets(methods).items()}


def camera_column_key(cameras: str) -> tuple[int, str]:
    return (COLUMN_ORDER.index(cameras) if cameras in COLUMN_ORDER else len(COLUMN_ORDER), cameras)


def _pct(x: float) -> str:
    return f"{100 * x:.0f}%"


def _cell_text(cell: dict[str, Any]) -> str:
    p = cell["pooled"]
    text = f"{_pct(cell['avg_rate'])} ({p['successes']}/{p['trials']}, {_pct(p['ci95'][0])}–{_pct(p['ci95'][1])})"
    if "vs_both" in cell:
        v = cell["vs_both"]
        text += f"; vs both: {v['only_this']} vs {v['only_both']}, p={v['p_value']:.3g}"
    return text


def ablation_markdown(table: dict[str, dict[str, Any]]) -> list[str]:
    """The table as markdown lines (none for an empty table)."""
    if not table:
        return []
    columns = sorted({c for row in table.values() for c in row}, key=camera_column_key)
    lines = ["## Camera-view ablation (the paper's Fig. 7)", "",
             ("Average success over the states run, pooled over training seeds (successes/trials, Wilson 95%); "
              "against both cameras: episodes won only by this camera set vs only by both, exact McNemar p."), "",
             "| Variant | " + " | ".join(columns) + " |", "|---|" + "---|" * len(columns)]
    for variant, row in table.items():
        lines.append(f"| {variant} | " + " | ".join(_cell_text(row[c]) if c in row else "–" for c in columns) + " |")
    return [*lines, ""]


def plot_ablation(table: dict[str, dict[str, Any]], path: Path) -> Path:
    """Grouped bars: per variant, the pooled rate of each camera set (Wilson whiskers, a dot per training seed)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    columns = sorted({c for row in table.values() for c in row}, key=camera_column_key)
    width = 0.8 / len(columns)
    fig, ax = plt.subplots(figsize=(2.2 * len(table) + 2, 3.6))
    for i, cameras in enumerate(columns):
        x = np.arange(len(table)) + (i - (len(columns) - 1) / 2) * width
        cells = [row.get(cameras) for row in table.values()]
        rate = np.array([c["avg_rate"] if c else np.nan for c in cells])
        low = [c["avg_rate"] - c["pooled"]["ci95"][0] if c else 0 for c in cells]
        high = [c["pooled"]["ci95"][1] - c["avg_rate"] if c else 0 for c in cells]
        bars = ax.bar(x, rate, width, yerr=[low, high], capsize=3, label=cameras, alpha=0.85)
        for xi, c in zip(x, cells):
            if c:
                seeds = list(c["avg_rate_by_training_seed"].values())
                ax.plot([xi] * len(seeds), seeds, "o", ms=3, color="k",
                        markerfacecolor=bars.patches[0].get_facecolor())
    ax.set_xticks(np.arange(len(table)), list(table))
    ax.set_ylim(0, 1.05)
    ax.set_ylabel("success rate (pooled, 95% Wilson CI)")
    ax.set_title("Camera views (dots: each training seed)")
    ax.legend(fontsize=8, ncol=len(columns), loc="lower center")
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path
