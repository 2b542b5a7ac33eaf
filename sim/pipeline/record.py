"""The step recorder: each step's record, written to the run's MCAP (docs/design.md §8).

Per step, in this order, all at the step's time: the departures, the ground truth, the
arrivals, the collisions and the signal head's state when it changed (what SUMO shows,
whoever set it); each host's accepted commands;
the agents' logs; the frames transmitted; the copies delivered and dropped; the
messages rejected, by reason; the faults that started or ended.
"""

from __future__ import annotations

from comms.medium import StepRadioLog
from comms.security.envelope import merge_reports
from logs import records as rec
from logs.copy_block import copy_block
from logs.recorder import Recorder
from sim.pipeline.step import StepRecord


class StepRecorder:
    """A step sink (sim.pipeline.step.StepSink) that writes to a Recorder."""

    def __init__(self, recorder: Recorder, tls_id: str = "") -> None:
        """tls_id: the junction's signal head, whose state the truth reports."""
        self.recorder = recorder
        self.tls_id = tls_id

    def __call__(self, step: StepRecord) -> None:
        t = step.t_ns
        self._truth(step, t)
        self._answers(step, t)
        self._radio(step.radio, t)
        if step.faults:
            self.recorder.write("/faults", rec.FaultEvents(events=[
                rec.FaultEvent(name=f.name, kind=f.kind, event=f.event) for f in step.faults]),
                t)
        rejected = step.answers.rejected + step.transport_rejected
        for reason, count in sorted(rejected.items()):
            self.recorder.write("/v2x/rejected", rec.Rejected(reason=reason, count=count), t)
        if step.answers.security:  # a secured run: the hosts' verdicts (docs/security.md)
            report = merge_reports(step.answers.security)
            rows = report.rejected
            self.recorder.write("/v2x/security", rec.SecurityVerdicts(
                verdicts=report.verdicts, frame_type=[x.frame_type for x in rows],
                sender=[x.sender for x in rows], seq=[x.seq for x in rows],
                receiver=[x.receiver for x in rows], verdict=[x.verdict for x in rows],
                signed=report.signed, verified=report.verified), t)

    def _truth(self, step: StepRecord, t: int) -> None:
        truth, write = step.truth, self.recorder.write
        if truth.departed:
            write("/sim/departed", rec.Departed(vehicles=truth.departed,
                                               depart_delay_s=truth.depart_delay_s), t)
        write("/sim/ground_truth", truth.ground_truth(), t)
        if truth.arrived:
            write("/sim/arrived", rec.Arrived(ids=truth.arrived), t)
        if truth.collisions:
            write("/sim/collisions", rec.Collisions(collisions=truth.collisions), t)
        if truth.light:
            write("/sim/light", rec.LightState(tls_id=self.tls_id, state=truth.light), t)

    def _answers(self, step: StepRecord, t: int) -> None:
        answers, write = step.answers, self.recorder.write
        for host in sorted(answers.commands):
            write("/cmd", rec.Commands(host=host, commands=answers.commands[host]), t)
        if answers.logs:
            write("/agents/log", rec.AgentLogs(logs=answers.logs), t)
        if answers.frames:
            encoded = None  # the frames' JSON as the hosts sent it, where it is written so
            if not self.recorder.packs("/v2x/tx"):
                encoded = b'{"frames":[' + b",".join(answers.frames_json) + b"]}"
            write("/v2x/tx", rec.Transmitted(frames=answers.frames),  # type: ignore[arg-type]
                  t, encoded)
        if answers.relayed:  # an attacker's replays (sent at t_k: agents.attacks)
            pairs = [(radio, f) for radio, frames in answers.relayed for f in frames]
            write("/v2x/relayed", rec.Relayed(
                radio=[radio for radio, _ in pairs], sent_ns=[t] * len(pairs),
                frames=[f for _, f in pairs]), t)  # type: ignore[misc]

    def _radio(self, radio: StepRadioLog, t: int) -> None:
        """The step's copies, as blocks of columns (logs.copy_block): no Python object per
        copy on the way to the log's writer."""
        delivered = copy_block(radio.delivered_chunks, delivered=True)
        if delivered is not None:
            self.recorder.write_copies("/v2x/delivered", delivered, t)
        dropped = copy_block(radio.dropped_chunks, delivered=False, reasons=radio.reasons)
        if dropped is not None:
            self.recorder.write_copies("/v2x/dropped", dropped, t)
