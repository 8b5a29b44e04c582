"""The six scenario states of the paper's Fig. 5 and a parser for state lists.

``python -m sim.states`` lists them. The geometry of each lives in :mod:`sim.layouts`.
"""

from __future__ import annotations

import argparse
import numbers
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class StateDef:
    id: int
    name: str
    description: str
    n_berries: int
    n_ripe: int  # ripe berries in the scene, the target included


STATES: dict[int, StateDef] = {s.id: s for s in (
    StateDef(0, "single", "one unoccluded ripe berry (baseline; never in training data)", 1, 1),
    StateDef(1, "unripe_in_front", "an unripe berry hangs directly in front of the target, hiding its picking "
             "point; a ripe berry hangs beside", 3, 2),
    StateDef(2, "wedged", "the target is wedged between two unripe berries pressing on both shoulders", 3, 1),
    StateDef(3, "crossed_peduncles", "two peduncles from either side cross just in front of the target's "
             "picking point", 3, 2),
    StateDef(4, "leaf_and_berry", "a leaf hangs over the picking point and an unripe berry sits low in front "
             "of the target", 2, 1),
    StateDef(5, "pair", "two-berry cluster: an unripe berry touches the target, half in front of it", 2, 1),
)}


def check_state(state: object, what: str = "state") -> int:
    """``state`` as one of :data:`STATES` (an integer, never ``True`` or ``1.0``), or ``ValueError``."""
    if isinstance(state, (bool, np.bool_)) or not isinstance(state, numbers.Integral) or int(state) not in STATES:
        raise ValueError(f"unknown {what} {state!r}; known states: {sorted(STATES)}")
    return int(state)


def state_arg(text: str) -> int:
    """argparse type of a one-state option (``--state 3``): one of :data:`STATES`."""
    try:
        return check_state(int(text))
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be a state in {sorted(STATES)}, got {text!r}") from None


state_arg.__name__ = "state"


def parse_states(text: str) -> list[int]:
    """Parse ``"all"``, ``"0,2,5"``, ``"1-5"`` or mixes like ``"0,2-4"``; ValueError on unknown states,
    an empty item and a state given twice (``"1,1"``, ``"1-3,2"``)."""
    if not isinstance(text, str) or not text.strip():
        raise ValueError("state list must be a non-empty string such as 'all', '0,2,5' or '1-5'")
    t = text.strip().lower()
    if t == "all":
        return sorted(STATES)
    out: list[int] = []
    for part in t.split(","):
        part = part.strip()
        try:
            if "-" in part:
                a, b = (int(x) for x in part.split("-", 1))
                if a > b:
                    raise ValueError
                ids = list(range(a, b + 1))
            else:
                ids = [int(part)]
        except ValueError:
            raise ValueError(f"bad state list item {part!r} in {text!r}") from None
        for i in ids:
            if i not in STATES:
                raise ValueError(f"unknown state {i}; known states: {sorted(STATES)}")
            if i in out:
                raise ValueError(f"state {i} given twice in {text!r} (every list option refuses duplicates)")
            out.append(i)
    return out


def _main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m sim.states", description="List the scenario states.")
    parser.parse_args(argv)
    for s in STATES.values():
        print(f"{s.id}  {s.name:<18} {s.n_berries} berries  {s.description}")
    return 0


if __name__ == "__main__":
    raise SystemExit(_main())
