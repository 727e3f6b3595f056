"""The training-loop skeleton that ``anerf fit`` and ``anerf train`` share.

:class:`TrainingLoop` owns what every run does around its steps: the budget (``iters``, ``minutes``, a
caller's cap on the steps of this call), the training clock (only the steps are timed: logging, evaluation
and checkpoints are not), SIGINT / SIGTERM (:func:`~anerf.train.run_folder.stop_on_signals`), the
agreement of every rank to stop at the same step (rank 0 decides, :meth:`RunFolder.keep_going`), the
progress bar, and closing the run folder. What a step does and when a trainer logs, evaluates or
checkpoints stay with the trainer::

    loop = TrainingLoop(folder, config, step=step, elapsed=elapsed, desc="fit", show_progress=True)
    for step in loop:            # the step to take (0-based); the loop times the body
        ...one optimisation step...
        loop.step_done()         # step + 1, the clock, the bar
        if loop.due(config.log_every) or loop.finished: ...
    loop.close()
"""

from __future__ import annotations

import math
import time
from typing import Any, Iterator

from anerf.progress import progress_bar
from anerf.train.run_folder import RunFolder, StopRequest, progress_total, stop_on_signals

__all__ = ["TrainingLoop"]


class TrainingLoop:
    """Steps of one call of a trainer, from ``step`` / ``elapsed`` (a resumed run's) to the budget.

    Args:
        folder: the run folder (its ranks' agreement to go on, closed by :meth:`close`).
        config: reads ``iters`` (``None``: no bound) and ``minutes`` (``None``: no time budget).
        step, elapsed: where the run stands (0, 0.0 for a new run).
        desc: the progress bar's label; ``show_progress``: draw it.
        max_steps: stop after this many steps in this call (tests; the run stays resumable).
    """

    def __init__(self, folder: RunFolder, config: Any, *, step: int = 0, elapsed: float = 0.0, desc: str,
                 show_progress: bool, max_steps: int | None = None) -> None:
        self.folder = folder
        self.iters = config.iters
        self.budget = config.minutes * 60.0 if config.minutes is not None else math.inf
        self.step, self.elapsed = step, elapsed
        self.max_steps = max_steps
        self.steps_this_call = 0
        self.stop: StopRequest | None = None
        self._t0 = 0.0
        # a time budget alone: the bar shows the iterations and their rate, not an ETA
        self.bar = progress_bar(total=progress_total(config), initial=step, desc=desc, unit="it",
                                disable=not show_progress)

    # ------------------------------------------------------------------ the budget
    @property
    def stop_requested(self) -> bool:
        return self.stop is not None and self.stop.requested

    @property
    def iters_done(self) -> bool:
        return self.iters is not None and self.step >= self.iters

    @property
    def finished(self) -> bool:
        """This rank's view of the end: iterations, time, a signal, or the caller's step cap."""
        return (self.iters_done or self.elapsed >= self.budget or self.stop_requested
                or (self.max_steps is not None and self.steps_this_call >= self.max_steps))

    def due(self, every: int) -> bool:
        """Whether the step just taken is a multiple of ``every``."""
        return self.step % every == 0

    # ------------------------------------------------------------------ the steps
    def __iter__(self) -> Iterator[int]:
        with stop_on_signals() as stop:  # SIGINT / SIGTERM: the trainer checkpoints and stops
            self.stop = stop
            # rank 0's clock and signals decide for everyone: all ranks stop at the same step
            while self.folder.keep_going(not self.finished):
                self._t0 = time.perf_counter()
                yield self.step

    def step_done(self) -> float:
        """Count the step taken since the iteration began; returns its duration (seconds)."""
        self.step += 1
        self.steps_this_call += 1
        dt = time.perf_counter() - self._t0
        self.elapsed += dt
        self.bar.update(1)
        return dt

    def close(self) -> None:
        """The bar (call before the final checkpoint, as the run's last output)."""
        self.bar.close()

    @property
    def signal_name(self) -> str | None:
        return None if self.stop is None else self.stop.name
