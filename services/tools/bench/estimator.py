"""``clipfix-bench estimator``: the contact estimator's cost, latency, throughput and memory."""

from __future__ import annotations

import math
import os
import time
from typing import Any

import numpy as np

from common.bus import BusConfig, ZenohBus
from common.profiles import profile_fraction
from common.wire.keys import Keys
from common.wire.messages import ArmState, Indicators
from common.wire.vocabulary import Role
from services.core.estimator import Bartlett, ContactEstimator, EstimatorConfig, Phase
from services.estimator.ticks import TickAssembler
from services.launch.processes import free_port, keep_cpu_for_the_sim, python_module, sim_cpu_args, spawn

TARGET_CORE_P99_US = 10.0
TARGET_BUS_P99_MS = 0.5
TARGET_REPLAY_SAMPLES_S = 200_000
CELL = "benchest"


class NaiveBartlett:
    """The obvious smoother: the full window's dot product at every sample, O(N)."""

    def __init__(self, n: int) -> None:
        a = (n + 1) // 2
        self.w = np.convolve(np.ones(a) / a, np.ones(n + 1 - a) / (n + 1 - a))
        self.buf: np.ndarray | None = None

    def push(self, x: float) -> float:
        if self.buf is None:
            self.buf = np.full(len(self.w), x)
        self.buf = np.roll(self.buf, -1)
        self.buf[-1] = x
        return float(self.w[::-1] @ self.buf)


def synthetic_trace(n: int, seed: int = 0) -> list[tuple[int, float, float, Phase, int, int]]:
    """Repeated clip-fixing attempts: contact 0.5 s at 6 N, insertion 3 s with a snap-in."""
    rng = np.random.default_rng(seed)
    out = []
    period = 3500
    noise = rng.normal(0.0, 0.15, n)
    for i in range(n):
        k, j = divmod(i, period)
        if j < 500:
            push, fc, phase, mp = 6.0, 6.0 if j > 100 else 0.0, Phase.CONTACT, 3 * k + 1
        else:
            t = (j - 500) * 1e-3
            push = 20.0 * profile_fraction(("linear", "log", "exp")[k % 3], t, 3.0)
            fc = push if push < 10.0 else 0.3
            phase, mp = Phase.INSERTION, 3 * k + 2
        out.append((i * 1_000_000, fc + float(noise[i]), push, phase, mp, k))
    return out


def _cost(est: ContactEstimator, trace: list[tuple[int, float, float, Phase, int, int]]) -> np.ndarray:
    costs = np.empty(len(trace))
    pc = time.perf_counter
    for i, s in enumerate(trace):
        t0 = pc()
        est.update(*s)
        costs[i] = pc() - t0
    return costs * 1e6


def bench_core(samples: int) -> dict[str, Any]:
    trace = synthetic_trace(samples)
    fast = _cost(ContactEstimator(), trace)
    naive_est = ContactEstimator()
    naive_est._smooth = NaiveBartlett(naive_est.config.samples(naive_est.config.window_s))  # type: ignore[assignment]
    naive = _cost(naive_est, trace[: samples // 4])

    def pct(a: np.ndarray) -> dict[str, float]:
        return {
            "p50_us": round(float(np.percentile(a, 50)), 3),
            "p99_us": round(float(np.percentile(a, 99)), 3),
        }

    f, nv = pct(fast), pct(naive)
    return {
        "samples": samples,
        "incremental": f,
        "naive_full_window": nv,
        "naive_over_incremental_p50": round(nv["p50_us"] / f["p50_us"], 2),
        "smoother_alone_p50_us": round(_smoother_cost(Bartlett(50)), 3),
        "naive_smoother_alone_p50_us": round(_smoother_cost(NaiveBartlett(50)), 3),
    }


def _smoother_cost(sm: Bartlett | NaiveBartlett, n: int = 50_000) -> float:
    xs = np.random.default_rng(1).normal(size=n).tolist()
    t0 = time.perf_counter()
    for x in xs:
        sm.push(x)
    return (time.perf_counter() - t0) / n * 1e6


def _state(arm: str) -> ArmState:
    z7 = np.zeros(7)
    pose = np.eye(4).reshape(16, order="F")
    return ArmState(
        stamp_ns=0, seq=0, arm=arm, q_rad=z7, dq_rad_s=z7, tau_J_Nm=z7, O_T_EE=pose, O_dP_EE=np.zeros(6),
        O_F_ext_hat_K=np.array([0.0, 3.0, 0.0, 0.0, 0.0, 0.0]), O_F_ff_K=np.array([0.0, 3.0, 0.0, 0, 0, 0]),
        control_command_success_rate=1.0, mp_id=0, grasping=True, wall_ns=0,
    )  # fmt: skip


def _feed(n: int, asm: TickAssembler, est: ContactEstimator, start: int = 0) -> float:
    """Push n ticks of both arms through assembler and core; returns seconds taken."""
    left, right = _state("left"), _state("right")
    t0 = time.perf_counter()
    for seq in range(start, start + n):
        # The same two message objects with a new tick number: the benchmark
        # measures the pipeline, not message construction.
        object.__setattr__(left, "seq", seq)
        object.__setattr__(right, "seq", seq)
        asm.add_state(left)
        for t in asm.add_state(right):
            est.update(t.stamp_ns, t.f_c_raw, t.f_push, t.phase, t.mp_id, t.attempt)
    return time.perf_counter() - t0


def _rss_kib() -> int:
    with open(f"/proc/{os.getpid()}/statm") as f:
        return int(f.read().split()[1]) * (os.sysconf("SC_PAGE_SIZE") // 1024)


def bench_throughput_and_memory(hour_ticks: int) -> dict[str, Any]:
    asm, est = TickAssembler(), ContactEstimator()
    minute = min(60_000, hour_ticks // 2)
    first = _feed(minute, asm, est)
    rss_minute = _rss_kib()
    middle = _feed(hour_ticks - 2 * minute, asm, est, start=minute)
    last = _feed(minute, asm, est, start=hour_ticks - minute)  # the same work, late in the run
    rss_hour = _rss_kib()
    return {
        "ticks": hour_ticks,
        "simulated_s": hour_ticks / 1000.0,
        "assembler_and_core_ticks_per_s": round(hour_ticks / (first + middle + last)),
        "us_per_tick_first_minute": round(first / minute * 1e6, 2),
        "us_per_tick_last_minute": round(last / minute * 1e6, 2),
        "rss_after_1_min_kib": rss_minute,
        "rss_after_run_kib": rss_hour,
        "rss_growth_kib": rss_hour - rss_minute,
    }


def bench_bus_latency(seconds: float, sim_cpu: int | None = None) -> dict[str, Any]:
    """Sim (real-time) and estimator as processes; latency from state publish to indicator publish.

    ``sim_cpu``: the CPU kept for the sim (:func:`services.launch.processes.keep_cpu_for_the_sim`), as
    ``clipfix-launch`` runs it; None: it shares them all.
    """
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    keys = Keys(CELL)
    sim_argv = ["--listen", endpoint, "--cell", CELL, "--log-level", "WARNING", *sim_cpu_args(sim_cpu)]
    sim = spawn("sim", python_module("services.sim", *sim_argv), echo=None)
    est = spawn("estimator", python_module("services.estimator", "--connect", endpoint, "--cell", CELL,
                                           "--log-level", "WARNING"), echo=None)  # fmt: skip
    lat: list[int] = []
    try:
        with ZenohBus(BusConfig(connect=(endpoint,))) as bus:
            ok = bus.wait_alive(
                [keys.alive(Role.SIM, Role.SIM), keys.alive(Role.ESTIMATOR, Role.ESTIMATOR)], 60.0
            )
            if not ok:
                raise RuntimeError("sim or estimator did not come up")

            def on(m: Indicators) -> None:
                lat.append(m.wall_ns - m.source_wall_ns)

            sub = bus.subscribe(keys.estimator_indicators(), on, expect=Indicators)
            time.sleep(1.0)  # let the processes reach steady state before measuring
            lat.clear()
            time.sleep(seconds)
            sub.undeclare()
    finally:
        est.stop()
        sim.stop()
    a = np.array(lat, dtype=float) / 1e6
    return {
        "seconds": seconds,
        "sim_cpu": sim_cpu,
        "indicators": int(a.size),
        "p50_ms": round(float(np.percentile(a, 50)), 4),
        "p99_ms": round(float(np.percentile(a, 99)), 4),
        "p99_9_ms": round(float(np.percentile(a, 99.9)), 4),
        "max_ms": round(float(a.max()), 3),
    }


def run(args: Any) -> dict[str, Any]:
    core = bench_core(args.samples)
    mem = bench_throughput_and_memory(args.hour_ticks)
    # Last: keeping a CPU for the sim confines this process to the others for good.
    bus = bench_bus_latency(args.bus_s, None if args.share_cpus else keep_cpu_for_the_sim())
    return {
        "benchmark": "estimator",
        "config": EstimatorConfig().__dict__,
        "core": core,
        "throughput_and_memory": mem,
        "bus_latency_state_to_indicators": bus,
        "targets": {
            "core_p99_us_max": TARGET_CORE_P99_US,
            "bus_p99_ms_max": TARGET_BUS_P99_MS,
            "replay_samples_s_min": TARGET_REPLAY_SAMPLES_S,
            "rss_growth_kib": 0,
        },
        "meets": {
            "core_p99": core["incremental"]["p99_us"] <= TARGET_CORE_P99_US,
            "bus_p99": bus["p99_ms"] <= TARGET_BUS_P99_MS,
            "replay_throughput": mem["assembler_and_core_ticks_per_s"] >= TARGET_REPLAY_SAMPLES_S,
            "no_memory_growth": mem["rss_growth_kib"] <= 0,
        },
        "_note": "throughput counts ticks (both arms' samples joined); see README for what replay adds",
        "_nan_guard": math.isfinite(core["incremental"]["p50_us"]),
    }
