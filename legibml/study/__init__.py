"""The paper's studies simulated in closed loop: H1 (tabletop) and H3 (warehouse).

``legibml study CONFIG`` (:func:`run_study`) runs Tung et al.'s conditions,
each searched with the learned model and with the shortest path, against
three kinds of simulated people (:mod:`legibml.study.people`), with a
simulated robot that acts on the :class:`~legibml.predictor.GoalPredictor`'s
belief (:mod:`legibml.study.tabletop`, :mod:`legibml.study.warehouse`), and
reports every measure with bootstrap intervals and paired differences
against the Baseline (:mod:`legibml.study.statistics`).
"""

from legibml.study.config import CONDITIONS, KINDS, StudyConfig, load_study_config
from legibml.study.people import ModelPeople, RecordedPeople
from legibml.study.statistics import Interval, bootstrap_mean, paired_difference
from legibml.study.study import Row, StudyResult, run_study
from legibml.study.timing import PersonVariation, Timing

__all__ = [
    "CONDITIONS",
    "KINDS",
    "Interval",
    "ModelPeople",
    "PersonVariation",
    "RecordedPeople",
    "Row",
    "StudyConfig",
    "StudyResult",
    "Timing",
    "bootstrap_mean",
    "load_study_config",
    "paired_difference",
    "run_study",
]
