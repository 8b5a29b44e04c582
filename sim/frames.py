"""Camera frames rendered when a policy first reads them, not when the world is observed.

Rendering the two wrist cameras costs several times the physics of a control step, and many
readers never look at some of them: the scripted expert reads none, the classical pipeline reads
the wrist-up camera when it perceives, a one-camera policy one of two. :class:`LazyFrames` is
the ``images`` mapping of a simulated :class:`~robot.interface.Observation`: each frame is
rendered (with the same seeded noise as an eager render) on first access and kept.

A frame can only show the world as it was when it was observed: once the world has stepped or
been reset, reading a frame that was never rendered raises :class:`StaleObservation` (frames
already read stay valid). Whoever needs frames later (a recorder) reads them before the step:
the rollout's ``Hook.on_observe``.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator, Mapping

from robot.interface import CameraFrame


class StaleObservation(RuntimeError):
    """A frame of an observation was first read after the world had moved on."""


class LazyFrames(Mapping[str, CameraFrame]):
    """``{camera: CameraFrame}`` rendered on first access while ``is_current()`` holds."""

    def __init__(self, names: tuple[str, ...], render: Callable[[str], CameraFrame],
                 is_current: Callable[[], bool]) -> None:
        self._names = tuple(names)
        self._render = render
        self._is_current = is_current
        self._frames: dict[str, CameraFrame] = {}

    def __getitem__(self, name: str) -> CameraFrame:
        frame = self._frames.get(name)
        if frame is not None:
            return frame
        if name not in self._names:
            raise KeyError(name)
        if not self._is_current():
            raise StaleObservation(f"camera {name!r} of an observation first read after the world moved on; "
                                   "read frames before the next act() or reset()")
        frame = self._frames[name] = self._render(name)
        return frame

    def __iter__(self) -> Iterator[str]:
        return iter(self._names)

    def __len__(self) -> int:
        return len(self._names)

    def __contains__(self, name: object) -> bool:
        return name in self._names

    @property
    def rendered(self) -> tuple[str, ...]:
        """The cameras rendered so far."""
        return tuple(n for n in self._names if n in self._frames)
