"""docs/results.md: what the project finds, from the sweeps that back it (`vtl results`).

The page is made, never written by hand: each section is a sweep's report (`vtl report`,
its figures copied beside the page under results/<sweep>/), and for the paper's
comparison and the servable ramp the table of the paper's claims (sim.studies.claims).
`make results` runs the sweeps and this; a reader reruns it from a clean clone.
"""

from __future__ import annotations

import re
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path

from sim.provenance import source_commit
from sim.studies.claims import claims_table
from sim.studies.common import ReportError
from sim.studies.report import code_commits, load_results, load_runs, make_report
from sim.studies.sweep import commits_text

PAGE = "results.md"
FIGURES_DIR = "results"


@dataclass(frozen=True)
class Section:
    key: str  # the option and the folder of its figures: paper, servable, capacity, faults
    title: str
    intro: str
    claims: bool  # the table of the paper's claims on it


SECTIONS = (
    Section("paper", "The paper's comparison (`experiments/paper.toml`)",
            "Every controller on the paper's ramp, 400, 800, 1600, 800, 400 pcu/lane/h, "
            "600 s a level, 1 % EVs. Its peak, 1600 pcu/lane/h on all eight inbound lanes, "
            "is a sum of critical lane volumes of 3200 veh/h, a degree of saturation near "
            "1.85 for a two-phase junction (HCM: 1900 pc/h/lane base saturation flow, over "
            "capacity above 1400): about twice what any controller here serves (the "
            "saturation test below). At the peak the queues only grow, and a waiting time "
            "there says how long the peak lasted as much as how a controller serves.",
            True),
    Section("servable", "The same on a ramp the junction serves (`experiments/servable.toml`)",
            "The paper's ramp with its peak at 700 pcu/lane/h (300, 500, 700, 500, 300), "
            "600 s a level: waits settle, and the comparison is stable.", True),
    Section("capacity", "Saturation test (`experiments/capacity.toml`)",
            "Constant demand on every approach lane, stepped up; a controller's capacity is "
            "the highest demand it serves with bounded queues (docs/metrics.md).", False),
    Section("faults", "Where each controller breaks (`experiments/faults.toml`)",
            "Every controller under i.i.d. and burst loss, latency and a road-side unit "
            "outage (docs/faults.md).", False),
)


def _relinked(markdown: str, prefix: str) -> str:
    """A report's figure links, relative to its own folder, made relative to the page;
    its title dropped (the section has its own)."""
    lines = markdown.splitlines()
    if lines and lines[0].startswith("# "):
        lines = lines[1:]
    text = "\n".join(lines)
    text = re.sub(r"!\[([^\]]*)\]\(([^)/]+)\)", lambda m: f"![{m[1]}]({prefix}/{m[2]})",
                  text)
    return re.sub(r"^(#+) ", lambda m: "#" * (len(m[1]) + 2) + " ", text, flags=re.M)


def make_results_page(sweeps: Mapping[str, Path], out_dir: Path) -> Path:
    """docs/results.md (out_dir/results.md) from the sweeps given, by section key; their
    figures under out_dir/results/<key>/. A sweep not given is said to be missing."""
    known = {s.key for s in SECTIONS}
    unknown = set(sweeps) - known
    if unknown:
        raise ReportError(f"unknown section(s) {sorted(unknown)}; give {sorted(known)}")
    if not sweeps:
        raise ReportError("no sweep given: give at least one of --paper, --servable, "
                          "--capacity, --faults")
    out_dir.mkdir(parents=True, exist_ok=True)
    text = ["# Results", "",
            f"Made by `vtl results` (code at {source_commit()[:12]}) from the sweeps below; "
            "every figure is a mean over seeds with its 95 % interval (Student's t). "
            "Definitions: docs/metrics.md. To make it again from a clean clone: "
            "`make results` (hours: it runs every sweep).", ""]
    for section in SECTIONS:
        text += [f"## {section.title}", ""]
        sweep_dir = sweeps.get(section.key)
        if sweep_dir is None:
            text += ["Not made for this page yet.", ""]
            continue
        figures = out_dir / FIGURES_DIR / section.key
        report = make_report(sweep_dir, figures, timeseries=False)
        text += [section.intro, ""]
        commits = code_commits(sweep_dir)
        if commits is not None:
            text += [f"Its runs were made by several versions of the code: "
                     f"{commits_text(commits)}.", ""]
        if section.claims:
            text += ["### The paper's claims", "",
                     claims_table(load_results(sweep_dir), load_runs(sweep_dir)), "",
                     "Waiting time here is the project's, over all the vehicles due in a "
                     "segment (docs/metrics.md); SUMO's tripinfo, which the paper's "
                     "scripts read, averages the vehicles that arrived only "
                     "(`mean_wait_s_nonev_arrived` in the tables); the total delay adds "
                     "the time spent waiting to enter.", ""]
        text += [_relinked(report.markdown.read_text(), f"{FIGURES_DIR}/{section.key}"), ""]
    page = out_dir / PAGE
    page.write_text("\n".join(text).rstrip() + "\n")
    return page
