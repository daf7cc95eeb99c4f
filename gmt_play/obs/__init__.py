"""Observation specs as data: terms, reference groups, histories; built-in layouts; spec files."""

from gmt_play.obs.builtin import BUILTIN_SPECS, GMT_OFFICIAL, GMT_PLAY, MJLAB_TRACKING
from gmt_play.obs.context import ObsContext, Reference
from gmt_play.obs.spec import HistoryGroup, ObsBuilder, ObsSpec, ReferenceGroup, SpecError, TermSpec
from gmt_play.obs.terms import TERMS

__all__ = [
    "BUILTIN_SPECS", "GMT_OFFICIAL", "GMT_PLAY", "MJLAB_TRACKING", "ObsContext", "Reference", "HistoryGroup",
    "ObsBuilder", "ObsSpec", "ReferenceGroup", "SpecError", "TermSpec", "TERMS",
]  # fmt: skip
