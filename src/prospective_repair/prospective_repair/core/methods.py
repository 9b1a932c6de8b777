"""The learners an experiment can run: one ``Method`` record each, all listed here.

A record says everything the batch runner and the command line need to know about a learner:
how to run one trial, which summary entries and files it adds beside the common ones, whether
it follows a curriculum, and which figures it draws. ``experiment`` looks methods up here and
never imports a learner's module itself, and no learner's module imports ``experiment``: the
dependencies run one way (experiment -> methods -> flat, prospective -> results), so adding a
learner is one record below, not an import hidden in a function.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path
from types import MappingProxyType

from .config import LEARNING_SECTIONS
from .flat import FLAT_ENCODING, run_flat_trial
from .prospective import run_prospective_trial, summarize_details, write_details
from .prospective_figures import write_run_figures

# (method, gmap, cfg, seed, trial, episodes, progress=None, **extra) -> the trial's arrays
TrialRunner = Callable[..., dict]
# (Experiment, ExperimentResult) -> summary.json entries beside the common ones
SummaryExtra = Callable[..., dict]
# (ExperimentResult, out folder) -> None, writing files beside curves.npz through ``results``
WriteExtra = Callable[..., None]


@dataclass(frozen=True)
class Method:
    """One learner as the batch runner sees it."""

    name: str
    run_trial: TrialRunner
    summarize_extra: SummaryExtra | None = None
    write_extra: WriteExtra | None = None
    # Runs a teacher's curriculum: the experiment carries it in ``extra['curriculum']`` and the
    # episode budget defaults to the curriculum's.
    curriculum: bool = False
    # Draws the method's own figures from a finished run folder (after summary.json is there).
    draw_figures: Callable[[Path], object] | None = None
    # The sections of the learning file its trial reads (``LearningConfig``'s fields): a sweep
    # cell's fingerprint holds these only, so that an edit of another section leaves its
    # finished cells as they are. A test runs every method with the other sections unreadable.
    reads: tuple[str, ...] = LEARNING_SECTIONS


METHODS: Mapping[str, Method] = MappingProxyType({m.name: m for m in (
    *(Method(name, run_flat_trial, reads=('world', 'q_learning', 'evaluation'))
      for name in FLAT_ENCODING),  # flat-paper, flat-full
    Method('prospective', run_prospective_trial, summarize_extra=summarize_details,
           write_extra=write_details, curriculum=True, draw_figures=write_run_figures),
)})


def get_method(name: str) -> Method:
    """The record of ``name``; a ValueError that names the known methods otherwise."""
    try:
        return METHODS[name]
    except KeyError:
        raise ValueError(f'unknown method {name!r} (known: {", ".join(METHODS)})') from None
