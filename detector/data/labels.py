"""The label codes of crowdsim's data: what an agent is, what each beam hit, and why a beam brought nothing back.

They are the values of the DROW annotation files' classes and of the crowdsim label sidecar
(:mod:`detector.data.sidecar`: ``agent_class``, ``beam_part``, ``beam_return``, ``beam_object``), so the data
format owns them; the simulator writes them (:mod:`crowdsim.sensor.ground_truth` re-exports them) and the
evaluation reads them (:mod:`detector.eval.breakdown`). numpy-free, torch-free.
"""
from __future__ import annotations

from enum import IntEnum

__all__ = ["AgentClass", "DROW_SUFFIX", "Part", "ReturnCause", "PHYSICAL_NO_RETURN", "NO_OBJECT"]


class AgentClass(IntEnum):
    """What an agent is. The DROW annotation files are, in this order, ``.wp``, ``.wa`` and ``.wc``."""

    PERSON = 0       # walking or standing person (DROW .wp)
    WALKER = 1       # person with a walking aid / rollator (DROW .wa)
    WHEELCHAIR = 2   # person in a wheelchair (DROW .wc)


DROW_SUFFIX = {AgentClass.PERSON: "wp", AgentClass.WALKER: "wa", AgentClass.WHEELCHAIR: "wc"}


class Part(IntEnum):
    """What one beam hit (``GroundTruth.beam_part``)."""

    NOTHING = 0      # no return
    WALL = 1         # static map
    LEFT_LEG = 2
    RIGHT_LEG = 3
    AID = 4          # walker tubes, wheelchair wheels and frame


class ReturnCause(IntEnum):
    """Whether one beam returned, and if not, why (``Scan.beam_return``, the sidecar's ``beam_return``)."""

    RETURNED = 0     # the sensor reported a range
    OUT_OF_RANGE = 1 # nothing within the maximum range: open space, a corridor longer than the range
    TOO_DARK = 2     # a surface within range, but too little light came back: dark, far or at a glancing angle
    GLASS = 3        # the beam passed through glass and nothing beyond it returned
    DROPOUT = 4      # a random dropout without a physical cause (ScannerSpec.dropout_prob)
    TOO_NEAR = 5     # nearer than the minimum range


#: the causes that are physical (all but a random dropout)
PHYSICAL_NO_RETURN = (ReturnCause.OUT_OF_RANGE, ReturnCause.TOO_DARK, ReturnCause.GLASS, ReturnCause.TOO_NEAR)

NO_OBJECT = -1       # ``beam_object`` for beams that hit a wall or nothing
