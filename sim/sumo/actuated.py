"""SUMO's own actuated light at the controlled junction (controller `actuated`).

The junction's static program (as netconvert built it, or as a user's network has it)
is copied into an additional file as a program of type ``actuated`` (SUMO's
gap-based actuated control, induction loops placed by SUMO itself): same phases,
green phases stretchable within [minDur, maxDur], an all-red after each yellow. The
network file is left as it is, so `fixed` and every other controller run on exactly the
same bytes.
"""

from __future__ import annotations

import xml.etree.ElementTree as ET
from pathlib import Path

import msgspec

from comms.quantities import NonNegative, Positive

ACTUATED_FILE_NAME = "actuated.add.xml"
PROGRAM_ID = "vtl-actuated"


class ActuatedConfig(msgspec.Struct, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """Parameters of SUMO's actuated program; defaults are SUMO's own (netconvert, MSActuated)."""

    min_green_s: Positive = 5.0  # netconvert --tls.min-dur default
    max_green_s: Positive = 50.0  # netconvert --tls.max-dur default
    max_gap_s: Positive = 3.0  # SUMO max-gap: a longer time gap at a detector ends green
    detector_gap_s: NonNegative = 2.0  # SUMO detector-gap: loops this many s before the line
    passing_time_s: Positive = 1.9  # SUMO passing-time default
    # All-red after each yellow, as in `fixed` and `etlsa` (netconvert's default program has
    # none; without it, left turners clearing the junction collide with the next green).
    all_red_s: NonNegative = 2.0

    def __post_init__(self) -> None:
        if self.max_green_s < self.min_green_s:
            raise ValueError(f"max_green_s ({self.max_green_s}) must be >= min_green_s "
                             f"({self.min_green_s})")


def _is_green(state: str) -> bool:
    return any(c in "Gg" for c in state) and "y" not in state


def write_actuated_program(net_file: Path, tls_id: str, cfg: ActuatedConfig,
                           out_path: Path) -> Path:
    """Write the actuated copy of `tls_id`'s first program to out_path (an additional file)."""
    root = ET.parse(net_file).getroot()
    logic = next((t for t in root.iter("tlLogic") if t.get("id") == tls_id), None)
    if logic is None:
        raise ValueError(f"no traffic light program {tls_id!r} in {net_file}")
    add = ET.Element("additional")
    out = ET.SubElement(add, "tlLogic", id=tls_id, type="actuated", programID=PROGRAM_ID,
                        offset="0")
    for key, value in (("max-gap", cfg.max_gap_s), ("detector-gap", cfg.detector_gap_s),
                       ("passing-time", cfg.passing_time_s)):
        ET.SubElement(out, "param", key=key, value=repr(value))
    for phase in logic.iter("phase"):
        state = phase.get("state", "")
        attrs = {"duration": phase.get("duration", "1"), "state": state}
        if _is_green(state):
            attrs |= {"duration": repr(cfg.min_green_s), "minDur": repr(cfg.min_green_s),
                      "maxDur": repr(cfg.max_green_s)}
        ET.SubElement(out, "phase", attrs)
        if "y" in state and cfg.all_red_s > 0:
            ET.SubElement(out, "phase", duration=repr(cfg.all_red_s), state="r" * len(state))
    ET.indent(add)
    out_path.write_text(ET.tostring(add, encoding="unicode") + "\n", encoding="utf-8")
    return out_path
