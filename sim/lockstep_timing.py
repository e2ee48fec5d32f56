"""Where the lockstep simulator's wall and CPU time go while stepping (``sim-summary.json``'s
``timing``): :class:`StepTiming`, per phase of :data:`STEP_PHASES` and per vessel."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any


#: the phases of a step, in order, as :class:`StepTiming` splits it
STEP_PHASES = ("pace", "sense", "send", "check", "wait_replies", "integrate")


@dataclass(kw_only=True)
class StepTiming:
    """Where the simulator's time goes while stepping, summed over the steps, in seconds of
    wall time (``time.perf_counter``) and of this thread's CPU (``time.thread_time``), per
    phase of :data:`STEP_PHASES`: pacing, sensing (scans and nav states), encoding and sending
    the frames, checking the instant's collisions and clearances and recording its trajectory
    rows (while the autopilots work on the frames), waiting for the replies (the CPU spent in
    it is the receiving: the replies' decoding and handling), integrating the world.
    Wall time beyond CPU time in a phase of its own work is time the process waited for a
    core. Per vessel: the reply latency (frame sent to its HIL_ACTUATOR_CONTROLS received)
    and how often it was the last to answer (the one the step waited for)."""

    steps: int = 0
    wall_s: dict[str, float] = field(default_factory=lambda: dict.fromkeys(STEP_PHASES, 0.0))
    cpu_s: dict[str, float] = field(default_factory=lambda: dict.fromkeys(STEP_PHASES, 0.0))
    reply_latency_sum_s: dict[int, float] = field(default_factory=dict)
    reply_latency_max_s: dict[int, float] = field(default_factory=dict)
    replies: dict[int, int] = field(default_factory=dict)
    last_to_answer: dict[int, int] = field(default_factory=dict)

    def add_step(self, marks: list[tuple[float, float]]) -> None:
        """One step's (wall, CPU) clock readings at the start and after each phase."""
        for phase, (w0, c0), (w1, c1) in zip(STEP_PHASES, marks, marks[1:]):
            self.wall_s[phase] += w1 - w0
            self.cpu_s[phase] += c1 - c0
        self.steps += 1

    def reply(self, sysid: int, latency_s: float) -> None:
        self.reply_latency_sum_s[sysid] = self.reply_latency_sum_s.get(sysid, 0.0) + latency_s
        self.reply_latency_max_s[sysid] = max(self.reply_latency_max_s.get(sysid, 0.0), latency_s)
        self.replies[sysid] = self.replies.get(sysid, 0) + 1

    def as_dict(self) -> dict[str, Any]:
        """Totals in seconds and per-step means in milliseconds (``sim-summary.json``)."""
        n = max(1, self.steps)
        return {
            "steps": self.steps,
            "wall_s": {k: round(v, 4) for k, v in self.wall_s.items()},
            "cpu_s": {k: round(v, 4) for k, v in self.cpu_s.items()},
            "wall_per_step_ms": {k: round(1e3 * v / n, 4) for k, v in self.wall_s.items()},
            "cpu_per_step_ms": {k: round(1e3 * v / n, 4) for k, v in self.cpu_s.items()},
            "reply_latency_mean_ms": {str(s): round(1e3 * self.reply_latency_sum_s[s] / self.replies[s], 4)
                                      for s in sorted(self.replies)},
            "reply_latency_max_ms": {str(s): round(1e3 * v, 3) for s, v in sorted(self.reply_latency_max_s.items())},
            "last_to_answer": {str(s): v for s, v in sorted(self.last_to_answer.items())},
        }
