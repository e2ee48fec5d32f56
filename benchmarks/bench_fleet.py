"""The whole fleet's speed: ``fleetpilot run`` end to end, its real-time factor and where the time goes.

    python benchmarks/bench_fleet.py [SCENARIO] [--runs 3] [--speedup max] [--vessels K] [--time-limit-s S]
                                     [--keep DIR] [--baseline-tree DIR]

Runs ``python -m autopilot run SCENARIO --no-plots`` (default ``missions/paper-obstacles.toml``,
default ``--speedup max``) as a child process on a free port base, everything over loopback UDP
as a user runs it, and prints for each run, side by side:

- wall time (the launcher's, as ``metrics.json`` has it: start-up, stepping, stop and report),
  simulation time and the real-time factor, and the same over the stepping alone
  (``sim-summary.json``);
- CPU seconds of every process (the simulator, each vessel autopilot, the launcher with its
  ground station), read from ``/proc/<pid>/stat`` every 50 ms until each exits (so the last
  50 ms at most are missed), as milliseconds per lockstep step and as a share of the wall
  time; with their context switches (involuntary ones mean the process waited for a core);
- the simulator's step: its own work (sensing, recording, encoding and sending, integrating)
  against its wait for the replies, in wall and CPU milliseconds (wall beyond CPU in its own
  work is time it waited for a core), and each vessel's reply latency (frame sent to answer
  received) and how often it was the last to answer;
- the link per step: datagrams and bytes between the simulator and the vessels (the
  simulator's endpoint counters), between the vessels and the ground station (the launcher's
  tlogs, which record everything the ground station hears and sends), and the machine's UDP
  total from ``/proc/net/snmp`` (system wide: the peer links are the rest; other processes
  on the machine add to it).

The load average before each run is printed: on a shared machine compare runs made at a low
load, and look at the spread over ``--runs``.

``--baseline-tree DIR`` compares two versions of the code side by side in one run: DIR is
another checkout of the project (e.g. ``git worktree add /tmp/before <commit>``); each of the
``--runs`` rounds runs the fleet once from DIR's code and once from this tree's, interleaved
(so both see the same machine load), and the real-time factors are printed side by side with
their ratio.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import socket
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

from autopilot.ports import FleetPorts

REPO = Path(__file__).resolve().parent.parent
DEFAULT_SCENARIO = REPO / "missions" / "paper-obstacles.toml"
SAMPLE_PERIOD_S = 0.05
CLOCK_TICKS_PER_S = os.sysconf("SC_CLK_TCK")
TLOG_TIMESTAMP_BYTES = 8
GCS_SYSID = 255


# ------------------------------------------------------------------------------------------------
# Processes: CPU time from /proc
# ------------------------------------------------------------------------------------------------
@dataclass(kw_only=True)
class ProcSample:
    name: str
    cpu_s: float = 0.0
    voluntary_switches: int = 0
    involuntary_switches: int = 0


def _proc_name(pid: int) -> str | None:
    """'sim', 'vessel-N', 'launcher' or 'bridge' from a process's command line."""
    try:
        argv = Path(f"/proc/{pid}/cmdline").read_bytes().split(b"\0")
    except OSError:
        return None
    args = [a.decode(errors="replace") for a in argv if a]
    if "autopilot" not in args:
        return None
    sub = args[args.index("autopilot") + 1] if args.index("autopilot") + 1 < len(args) else ""
    if sub == "vessel" and "--sysid" in args:
        return f"vessel-{args[args.index('--sysid') + 1]}"
    return {"run": "launcher", "sim": "sim", "bridge": "bridge"}.get(sub)


def _children(pid: int) -> list[int]:
    try:
        text = Path(f"/proc/{pid}/task/{pid}/children").read_text()
    except OSError:
        return []
    return [int(x) for x in text.split()]


def _sample(pid: int, into: dict[int, ProcSample], *, root_pid: int) -> None:
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
        status = Path(f"/proc/{pid}/status").read_text()
    except OSError:
        return
    fields = stat[stat.rindex(")") + 2:].split()
    cpu_s = (int(fields[11]) + int(fields[12])) / CLOCK_TICKS_PER_S  # utime, stime
    sample = into.get(pid)
    if sample is None:
        name = _proc_name(pid)
        if name is None or (name == "launcher" and pid != root_pid):
            return  # not ours, or a child between fork and exec (it still has the launcher's command line)
        sample = into[pid] = ProcSample(name=name)
    sample.cpu_s = cpu_s
    vol = re.search(r"^voluntary_ctxt_switches:\s+(\d+)", status, re.M)
    invol = re.search(r"^nonvoluntary_ctxt_switches:\s+(\d+)", status, re.M)
    sample.voluntary_switches = int(vol.group(1)) if vol else 0
    sample.involuntary_switches = int(invol.group(1)) if invol else 0


class ProcessSampler(threading.Thread):
    """Samples the CPU time of a process and its descendants until told to stop."""

    def __init__(self, root_pid: int) -> None:
        super().__init__(name="proc-sampler", daemon=True)
        self.root_pid = root_pid
        self.samples: dict[int, ProcSample] = {}
        self._stop_event = threading.Event()

    def run(self) -> None:
        while not self._stop_event.is_set():
            stack = [self.root_pid]
            while stack:
                pid = stack.pop()
                _sample(pid, self.samples, root_pid=self.root_pid)
                stack.extend(_children(pid))
            self._stop_event.wait(SAMPLE_PERIOD_S)

    def stop(self) -> None:
        self._stop_event.set()
        self.join(timeout=5.0)


# ------------------------------------------------------------------------------------------------
# The machine: busy CPU and UDP datagrams
# ------------------------------------------------------------------------------------------------
def machine_counters() -> dict[str, float]:
    """Busy and total CPU seconds of the machine, UDP datagrams in and out (system wide)."""
    cpu = Path("/proc/stat").read_text().splitlines()[0].split()[1:]
    ticks = [int(x) for x in cpu]
    idle = ticks[3] + ticks[4]  # idle + iowait
    udp = [line.split() for line in Path("/proc/net/snmp").read_text().splitlines() if line.startswith("Udp:")]
    udp_values = dict(zip(udp[0][1:], map(int, udp[1][1:])))
    return {"cpu_total_s": sum(ticks) / CLOCK_TICKS_PER_S, "cpu_busy_s": (sum(ticks) - idle) / CLOCK_TICKS_PER_S,
            "udp_in": udp_values.get("InDatagrams", 0), "udp_out": udp_values.get("OutDatagrams", 0)}


# ------------------------------------------------------------------------------------------------
# The ground station's tlogs: what it heard and sent, per vessel
# ------------------------------------------------------------------------------------------------
def tlog_counts(path: Path) -> dict[str, int]:
    """Messages and frame bytes in a tlog, split into from the vessel and from the ground
    station (the frame's source system)."""
    data = path.read_bytes()
    out = {"vessel_msgs": 0, "vessel_bytes": 0, "gcs_msgs": 0, "gcs_bytes": 0}
    i = 0
    while i + TLOG_TIMESTAMP_BYTES < len(data):
        j = i + TLOG_TIMESTAMP_BYTES
        magic = data[j]
        if magic == 0xFD:  # MAVLink 2: magic len incompat compat seq sys comp msgid(3) payload crc(2) [sig 13]
            length = 12 + data[j + 1] + (13 if data[j + 2] & 0x01 else 0)
            src = data[j + 5]
        elif magic == 0xFE:  # MAVLink 1: magic len seq sys comp msgid payload crc(2)
            length = 8 + data[j + 1]
            src = data[j + 3]
        else:
            raise ValueError(f"{path}: not a tlog frame at byte {j}")
        who = "gcs" if src == GCS_SYSID else "vessel"
        out[f"{who}_msgs"] += 1
        out[f"{who}_bytes"] += length
        i = j + length
    return out


# ------------------------------------------------------------------------------------------------
# One run
# ------------------------------------------------------------------------------------------------
def free_port_base() -> int:
    for base in range(20_000, 40_000, 100):
        ports = FleetPorts(port_base=base)
        wanted = [ports.gcs_output, ports.sim_hil] + [ports.vessel_gcs(s) for s in range(1, 61)] + [
            ports.vessel_peer(s) for s in range(1, 61)]
        socks = []
        try:
            for port in wanted:
                s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
                socks.append(s)
                s.bind((ports.host, port))
            return base
        except OSError:
            continue
        finally:
            for s in socks:
                s.close()
    raise RuntimeError("no free range of UDP ports on loopback")


def variant(scenario: Path, *, vessels: int | None, time_limit_s: float | None) -> Path:
    """A copy of the scenario with only its first ``vessels`` vessels (``listens_to`` dropped:
    every follower then listens to the leader) and/or another ``time_limit_s``, next to the
    original so that a relative chart path still resolves; the caller deletes it."""
    text = scenario.read_text(encoding="utf-8")
    if vessels is not None:
        head, *blocks = re.split(r"(?m)^(?=\[\[vessels\]\])", text)
        tail = ""
        if blocks:  # the last vessel block runs into whatever table follows it
            last = blocks[-1]
            m = re.search(r"(?m)^\[(?!\[vessels\]\])", last[1:])
            if m:
                blocks[-1], tail = last[:m.start() + 1], last[m.start() + 1:]
        head = re.sub(r"(?m)^listens_to\s*=.*$", "", head)
        text = head + "".join(blocks[:vessels]) + tail
    if time_limit_s is not None:
        text, n = re.subn(r"(?m)^time_limit_s\s*=.*$", f"time_limit_s = {time_limit_s}", text)
        if n != 1:
            raise SystemExit(f"{scenario}: no time_limit_s line to change")
    path = scenario.parent / f".bench-{os.getpid()}-{scenario.name}"
    path.write_text(text, encoding="utf-8")
    return path


@dataclass(kw_only=True)
class RunResult:
    exit_status: int
    load_before: tuple[float, float, float]
    metrics: dict
    summary: dict
    procs: list[ProcSample]
    machine: dict[str, float]
    tlogs: dict[int, dict[str, int]] = field(default_factory=dict)


def one_run(scenario: Path, *, speedup: str, out: Path, tree: Path = REPO) -> RunResult:
    load = os.getloadavg()
    base = free_port_base()
    argv = [sys.executable, "-m", "autopilot", "run", str(scenario), "--no-plots", "--speedup", speedup,
            "--port-base", str(base), "--out", str(out)]
    before = machine_counters()
    with open(out.parent / f"{out.name}.stdout", "w", encoding="utf-8") as stdout:
        # ``python -m autopilot`` imports the package from its working directory first: ``tree``'s code
        child = subprocess.Popen(argv, stdout=stdout, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL, cwd=tree,
                                 env=dict(os.environ, PYTHONPATH=str(tree)))
        sampler = ProcessSampler(child.pid)
        sampler.start()
        try:
            status = child.wait(timeout=3600)
        finally:
            sampler.stop()
            if child.poll() is None:
                child.kill()
                child.wait()
    after = machine_counters()
    machine = {k: after[k] - before[k] for k in after}
    metrics = json.loads((out / "metrics.json").read_text()) if (out / "metrics.json").exists() else {}
    summary = json.loads((out / "sim-summary.json").read_text()) if (out / "sim-summary.json").exists() else {}
    tlogs = {int(p.stem.split("-")[1]): tlog_counts(p) for p in sorted(out.glob("vessel-*.tlog"))}
    return RunResult(exit_status=status, load_before=load, metrics=metrics, summary=summary,
                     procs=sorted(sampler.samples.values(), key=_proc_order), machine=machine, tlogs=tlogs)


def _proc_order(p: ProcSample) -> tuple[int, int, str]:
    if p.name == "sim":
        return (0, 0, "")
    if p.name.startswith("vessel-"):
        return (1, int(p.name.split("-")[1]), "")
    return (2, 0, p.name)


# ------------------------------------------------------------------------------------------------
# Report
# ------------------------------------------------------------------------------------------------
def report(r: RunResult, label: str) -> list[str]:
    m, s = r.metrics, r.summary
    wall = m.get("wall_time_s") or float("nan")
    sim_t = m.get("sim_time_s") or s.get("sim_time_s") or float("nan")
    steps = s.get("steps") or 0
    step_wall = s.get("wall_time_s") or float("nan")
    per_step = 1.0 / steps if steps else float("nan")
    lines = [
        f"{label}: exit {r.exit_status}, load average before {r.load_before[0]:.2f}",
        f"  wall {wall:.1f} s for {sim_t:.1f} s simulated: {sim_t / wall:.1f}x real time "
        f"(stepping {step_wall:.1f} s, {steps} steps of {s.get('step_s', 0):g} s: {s.get('realtime_factor', 0):.1f}x; "
        f"the other {wall - step_wall:.1f} s are start-up, mission upload, stop and report)",
        f"  {'process':<10} {'CPU s':>7} {'ms/step':>8} {'% of wall':>9} {'ctx vol':>8} {'invol':>7}",
    ]
    total = 0.0
    for p in r.procs:
        total += p.cpu_s
        lines.append(f"  {p.name:<10} {p.cpu_s:7.2f} {p.cpu_s * per_step * 1e3:8.3f} {100 * p.cpu_s / wall:8.0f}% "
                     f"{p.voluntary_switches:8d} {p.involuntary_switches:7d}")
    busy = r.machine["cpu_busy_s"]
    cores = os.cpu_count() or 1
    lines.append(f"  {'all':<10} {total:7.2f} {total * per_step * 1e3:8.3f} {100 * total / wall:8.0f}%   "
                 f"(machine busy {busy:.1f} CPU s = {100 * busy / (wall * cores):.0f}% of {cores} cores)")
    t = s.get("timing")
    if t:  # (a summary of before the CPU split has per_step_ms, wall only)
        wall_ms = t.get("wall_per_step_ms") or t["per_step_ms"]
        cpu_ms = t.get("cpu_per_step_ms") or dict.fromkeys(wall_ms, float("nan"))
        lines.append("  simulator per step, ms wall (CPU): " + ", ".join(
            f"{k} {wall_ms[k]:.3f} ({cpu_ms[k]:.3f})" for k in wall_ms))
        own_wall = sum(v for k, v in wall_ms.items() if k not in ("wait_replies", "pace"))
        own_cpu = sum(v for k, v in cpu_ms.items() if k not in ("wait_replies", "pace"))
        lines.append(f"    own work {own_wall:.3f} ({own_cpu:.3f}), waiting for replies {wall_ms['wait_replies']:.3f} "
                     f"(of it receiving {cpu_ms['wait_replies']:.3f})")
        lines.append("  reply latency mean/max ms, times last: " + "  ".join(
            f"{v}: {t['reply_latency_mean_ms'][v]:.2f}/{t['reply_latency_max_ms'][v]:.0f}, "
            f"{t['last_to_answer'].get(v, 0)}" for v in t["reply_latency_mean_ms"]))
    link = s.get("link")
    if link and steps:
        lines.append(f"  link per step: sim->vessels {link['datagrams_out'] * per_step:.2f} datagrams "
                     f"{link['bytes_out'] * per_step:.0f} B ({link['messages_out'] * per_step:.2f} msgs); "
                     f"vessels->sim {link['datagrams_in'] * per_step:.2f} datagrams {link['bytes_in'] * per_step:.0f} B"
                     + (f" in {link['wakes'] * per_step:.2f} wakes" if "wakes" in link else ""))
    if r.tlogs and steps:
        v_msgs = sum(c["vessel_msgs"] for c in r.tlogs.values())
        v_bytes = sum(c["vessel_bytes"] for c in r.tlogs.values())
        g_msgs = sum(c["gcs_msgs"] for c in r.tlogs.values())
        lines.append(f"                 vessels->gcs {v_msgs * per_step:.2f} msgs {v_bytes * per_step:.0f} B; "
                     f"gcs->vessels {g_msgs * per_step:.3f} msgs (tlogs)")
    if steps:
        lines.append(f"                 machine UDP {r.machine['udp_out'] * per_step:.1f} datagrams out, "
                     f"{r.machine['udp_in'] * per_step:.1f} in (system wide; peers are the rest)")
    return lines


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("scenario", nargs="?", type=Path, default=DEFAULT_SCENARIO)
    parser.add_argument("--runs", type=int, default=1, help="runs, one after the other (default 1)")
    parser.add_argument("--speedup", default="max", help="--speedup of the run (default max)")
    parser.add_argument("--vessels", type=int, default=None, metavar="K", help="only the scenario's first K vessels")
    parser.add_argument("--time-limit-s", type=float, default=None, metavar="S",
                        help="stop the mission after S s of simulation time (the run then exits 1: for CPU per "
                             "step, not for the real-time factor of the whole mission)")
    parser.add_argument("--keep", type=Path, default=None, metavar="DIR", help="keep the runs' outputs in DIR")
    parser.add_argument("--baseline-tree", type=Path, default=None, metavar="DIR",
                        help="another checkout of the project: run its code and this tree's, interleaved, and "
                             "print the real-time factors side by side")
    args = parser.parse_args()
    baseline = args.baseline_tree.resolve() if args.baseline_tree else None
    if baseline is not None and not (baseline / "autopilot" / "__init__.py").is_file():
        print(f"bench_fleet: --baseline-tree {baseline}: not a checkout of the project (no autopilot/)", file=sys.stderr)
        return 2
    pairs: list[tuple[float | None, float | None]] = []
    scenario = args.scenario.resolve()
    results: list[RunResult] = []
    with tempfile.TemporaryDirectory(prefix="bench-fleet-") as tmp:
        work = args.keep or Path(tmp)
        work.mkdir(parents=True, exist_ok=True)
        changed = args.vessels is not None or args.time_limit_s is not None
        path = variant(scenario, vessels=args.vessels, time_limit_s=args.time_limit_s) if changed else scenario
        try:
            print(f"fleetpilot run {args.scenario} --speedup {args.speedup} --no-plots"
                  + (f" (first {args.vessels} vessels)" if args.vessels else "")
                  + (f" (time limit {args.time_limit_s:g} s)" if args.time_limit_s else "")
                  + f"; {os.cpu_count()} cores", flush=True)
            for i in range(args.runs):
                before = None
                if baseline is not None:
                    b = one_run(path, speedup=args.speedup, out=work / f"baseline-{i + 1}", tree=baseline)
                    print("\n".join(report(b, f"run {i + 1}, baseline {baseline}")), flush=True)
                    before = b.metrics.get("realtime_factor") if b.exit_status == 0 else None
                r = one_run(path, speedup=args.speedup, out=work / f"run-{i + 1}")
                results.append(r)
                print("\n".join(report(r, f"run {i + 1}" + (f", this tree {REPO}" if baseline else ""))), flush=True)
                pairs.append((before, r.metrics.get("realtime_factor") if r.exit_status == 0 else None))
        finally:
            if path != scenario:
                path.unlink(missing_ok=True)
    if baseline is not None:
        print(f"{'round':>5} {'baseline x':>11} {'this tree x':>12} {'ratio':>7}")
        for i, (b, a) in enumerate(pairs):
            ratio = a / b if a and b else float("nan")
            print(f"{i + 1:5d} {b or float('nan'):11.1f} {a or float('nan'):12.1f} {ratio:7.3f}")
        done = [(b, a) for b, a in pairs if a and b]
        if done:
            print(f"median real-time factor: baseline {statistics.median(b for b, _ in done):.1f}, this tree "
                  f"{statistics.median(a for _, a in done):.1f}, ratio of medians "
                  f"{statistics.median(a for _, a in done) / statistics.median(b for b, _ in done):.3f}")
    rtfs = [r.metrics["realtime_factor"] for r in results if r.metrics.get("realtime_factor")]
    if len(rtfs) > 1:
        print(f"real-time factor over {len(rtfs)} runs: min {min(rtfs):.1f}, median {statistics.median(rtfs):.1f}, "
              f"max {max(rtfs):.1f}")
    return 0 if all(r.exit_status == 0 for r in results) else 1


if __name__ == "__main__":
    raise SystemExit(main())
