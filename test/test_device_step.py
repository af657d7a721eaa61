"""The CPU planning step against stored references (bit for bit on a machine like the one that
made a reference, within the measured float32 rounding tolerance on any machine), the
device-resident form equal to the host form within that tolerance, no host round trip inside
it, and on CUDA (when present) the same plans as on the CPU within a stated tolerance."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch
from plan_reference import (
    CASES,
    deviation,
    machine,
    mismatches,
    open_loop,
    planner_for,
    references,
    replayed_observations,
    student_weights_sha256,
    trace,
)

from iann_mppi_ros.core.biased_mppi import BiasedMppi, SamplingMode
from iann_mppi_ros.core.planner import STAGES, IannMppiPlanner
from sim_node.config import per_step_scenario
from sim_node.world import TrafficWorld

CUDA = torch.cuda.is_available()
needs_cuda = pytest.mark.skipif(not CUDA, reason="no CUDA device: torch.cuda.is_available() "
                                "is False (the CPU tests above cover the same code path)")
# CUDA vs CPU plans, same noise: within 0.1 % of each control's range (steering [-0.1, 0.1]
# rad, acceleration [-0.5, 0.5] m/s^2). Float32 kernels round differently on the GPU (its exp,
# sin, matmul and LSTM), and MPPI's exp(-J / lambda) turns a 1e-6 relative change of J into
# about 1e-5 of a weight.
CUDA_TOLERANCE = {"steering": 2e-4, "acceleration": 1e-3}
REFERENCES = references()


def float32_tolerance(case: str) -> dict[str, float]:
    """How far float32 rounding alone moves this case's plans: the largest of the stored
    references' measured tolerances (test/plan_reference.py: measure_tolerance)."""
    cases = [ref["tolerance"]["cases"][case] for ref in REFERENCES.values()]
    return {key: max(c[key] for c in cases) for key in cases[0]}


@pytest.fixture(autouse=True)
def one_thread():
    threads = torch.get_num_threads()
    torch.set_num_threads(1)  # the reference was made with one thread
    yield
    torch.set_num_threads(threads)


def _skip_if_student_weights_changed(case: str, reference: dict) -> None:
    if CASES[case][0] == "student" and reference["student_sha256"] != student_weights_sha256():
        pytest.skip("the shipped student weights changed since the reference was made: "
                    "remake it with `python test/plan_reference.py` on the revision before "
                    "the planner change under test")


@pytest.mark.parametrize("case", sorted(CASES))
def test_cpu_step_is_bit_identical_to_the_stored_reference(case):
    """Closed loop, so one differing bit in one command changes every later observation. Only
    against a reference made on a machine like this one: float32 kernels round differently on
    other CPUs, so elsewhere the open-loop test below holds instead."""
    here = machine()
    mine = [r for r in REFERENCES.values() if not mismatches(r["machine"], here)]
    if not mine:
        differing = {name: mismatches(r["machine"], here) for name, r in REFERENCES.items()}
        pytest.skip(f"no stored reference was made on a machine like this one "
                    f"(torch CPU capability {here['torch_cpu_capability']}, "
                    f"{here['cpu_vendor']}); the recorded fields that differ: {differing}. "
                    "Make one with `python test/plan_reference.py` on the revision before "
                    "the change under test")
    for reference in mine:
        _skip_if_student_weights_changed(case, reference)
        assert trace(case) == reference["traces"][case]


@pytest.mark.parametrize("name", sorted(REFERENCES))
@pytest.mark.parametrize("case", sorted(CASES))
def test_cpu_step_matches_every_stored_reference_open_loop(case, name):
    """On any machine: each reference's observations (its commands replayed through the
    simulator), planned on here in turn, give its commands and control sequences within the
    float32 rounding tolerance measured for it."""
    reference = REFERENCES[name]
    _skip_if_student_weights_changed(case, reference)
    if reference["machine"]["torch"].split(".")[:2] != torch.__version__.split(".")[:2]:
        pytest.skip(f"{name} was made with torch {reference['machine']['torch']}, this is "
                    f"{torch.__version__} (its sampling noise may differ)")
    stored = reference["traces"][case]
    worst = deviation(open_loop(case, replayed_observations(case, stored)), stored)
    tolerance = reference["tolerance"]["cases"][case]
    assert all(worst[k] <= tolerance[k] for k in tolerance), (worst, tolerance)


def test_the_open_loop_tolerance_catches_a_planner_change():
    """The tolerance is tight: a 1 % change of the MPPI temperature lambda, far below what any
    behaviour change does, takes the cv case outside it."""
    name, reference = next(iter(REFERENCES.items()))
    stored = reference["traces"]["cv"]
    changed = planner_for("cv")
    changed.optimizer.temperature *= 1.01
    worst = deviation(open_loop("cv", replayed_observations("cv", stored), changed), stored)
    tolerance = reference["tolerance"]["cases"]["cv"]
    assert any(worst[k] > tolerance[k] for k in tolerance), (name, worst, tolerance)


@pytest.mark.skipif(torch.backends.cpu.get_cpu_capability() == "DEFAULT",
                    reason="torch already runs its default (non-vectorized) kernels here")
def test_the_open_loop_comparison_holds_under_torch_default_kernels():
    """ATEN_CPU_CAPABILITY=default swaps torch's vectorized kernels for its scalar ones, which
    round differently: the comparison must not depend on which ones run."""
    env = {**os.environ, "ATEN_CPU_CAPABILITY": "default"}
    result = subprocess.run(
        [sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", __file__,
         "-k", "matches_every_stored_reference_open_loop"],
        cwd=Path(__file__).parents[1], env=env, capture_output=True, text=True, timeout=600)
    assert result.returncode == 0, result.stdout[-3000:] + result.stderr[-2000:]
    assert f"{len(CASES) * len(REFERENCES)} passed" in result.stdout, result.stdout[-2000:]


def test_stage_timing_changes_nothing_and_accounts_for_the_step():
    timed = planner_for("student")
    timed.stage_timing = True
    traced = trace("student", timed)
    assert traced == trace("student")  # same commands with and without the stage clock
    timed.reset()
    result = timed.plan(_observations("student", 1)[0])
    stages = result.extras["stage_ms"]
    assert tuple(stages) == STAGES
    assert all(ms >= 0.0 for ms in stages.values())
    # The stages tile the step: their sum is the step up to the last lap's few microseconds.
    assert result.solve_time_ms <= sum(stages.values()) <= result.solve_time_ms + 0.5
    assert "stage_ms" not in planner_for("cv").plan(_observations("cv", 1)[0]).extras


def _observations(case: str, count: int) -> list:
    """Observations of the host planner's own closed loop (the open-loop inputs below), in
    the scenario the stored references and their measured tolerances are of."""
    planner = planner_for(case)
    world = TrafficWorld(per_step_scenario())
    seed = CASES[case][3]
    obs = world.reset(seed, "probabilistic")
    planner.reset(seed)
    out = []
    for _ in range(count):
        out.append(obs)
        result = planner.plan(obs)
        obs, status = world.step((result.steering, result.acceleration))
        assert not status.done
    return out


def _compare(reference: IannMppiPlanner, other: IannMppiPlanner, observations: list,
             tolerance: dict[str, float]) -> dict[str, float]:
    """Both planners on the same observations (each keeps its own warm start); the largest
    command differences, asserted within ``tolerance``."""
    worst = {"steering": 0.0, "acceleration": 0.0}
    for obs in observations:
        a, b = reference.plan(obs), other.plan(obs)
        for name in worst:
            worst[name] = max(worst[name], abs(getattr(a, name) - getattr(b, name)))
        assert b.best_sample_cost == pytest.approx(a.best_sample_cost, rel=1e-4, abs=1e-4)
        for mode, share in a.mode_weight_share.items():
            assert b.mode_weight_share[mode] == pytest.approx(share, abs=1e-3)
        np.testing.assert_allclose(b.controls[:, 0], a.controls[:, 0],
                                   atol=tolerance["steering"])
        np.testing.assert_allclose(b.controls[:, 1], a.controls[:, 1],
                                   atol=tolerance["acceleration"])
    return worst


@pytest.mark.parametrize("case", sorted(CASES))
def test_device_resident_form_on_cpu_matches_the_host_form(case):
    """The GPU's code path (masks on the device, no host checks) run on the CPU."""
    host, resident = planner_for(case), planner_for(case)
    resident.device_resident = True
    assert resident.objective.device_resident and not host.objective.device_resident
    seed = CASES[case][3]
    host.reset(seed)
    resident.reset(seed)
    worst = _compare(host, resident, _observations(case, CASES[case][2]),
                     float32_tolerance(case))
    assert worst["acceleration"] > 0.0 or worst["steering"] > 0.0 or case != "student", \
        "the two forms round differently: identical plans mean the switch did nothing"


class _HostReads:
    """Counts tensor-to-host reads (float(), int(), bool(), item, tolist, numpy, cpu) outside
    the planner's one copy (``IannMppiPlanner._to_host``)."""

    NAMES = ("__float__", "__int__", "__bool__", "__index__", "item", "tolist", "numpy", "cpu")

    def __init__(self, monkeypatch: pytest.MonkeyPatch, planner: IannMppiPlanner) -> None:
        self.reads: list[str] = []
        self.copies = 0
        self.inside_copy = False
        for name in self.NAMES:
            monkeypatch.setattr(torch.Tensor, name, self._wrap(name, getattr(torch.Tensor, name)))
        to_host = planner._to_host

        def counted(packed):
            self.copies += 1
            self.inside_copy = True
            try:
                return to_host(packed)
            finally:
                self.inside_copy = False
        monkeypatch.setattr(planner, "_to_host", counted)

    def _wrap(self, name, original):
        def wrapper(tensor, *args, **kwargs):
            if not self.inside_copy:
                self.reads.append(name)
            return original(tensor, *args, **kwargs)
        return wrapper


@pytest.mark.parametrize("case", ["cv", "student"])
def test_device_resident_step_reads_the_host_only_for_the_command(case, monkeypatch):
    observations = _observations(case, 3)
    resident, host = planner_for(case), planner_for(case)
    resident.device_resident = True
    for planner in (resident, host):
        planner.plan(observations[0])  # caches (constants, the model's encoding) warm
    counter = _HostReads(monkeypatch, resident)
    for obs in observations[1:]:
        resident.plan(obs)
    assert counter.reads == []
    assert counter.copies == 2
    counter = _HostReads(monkeypatch, host)  # the host form does read: the test can fail
    host.plan(observations[1])
    assert "cpu" in counter.reads and "__float__" in counter.reads


def test_device_resident_step_refuses_all_non_finite_costs_like_the_host_step(monkeypatch):
    obs = _observations("cv", 1)[0]
    for resident in (False, True):
        planner = planner_for("cv")
        planner.device_resident = resident
        original = type(planner.objective).finish  # the samples' J terms, as the step takes them

        def nan_costs(self, *args, _original=original):
            return _original(self, *args) * float("nan")
        monkeypatch.setattr(type(planner.objective), "finish", nan_costs)
        mean = planner.mean.clone()
        with pytest.raises(FloatingPointError, match="non-finite cost"):
            planner.plan(obs)
        assert torch.equal(planner.mean, mean)  # warm start untouched
        monkeypatch.undo()


def _with_cpu_noise(planner: IannMppiPlanner, seed: int) -> None:
    """Make a CUDA planner draw its sampling noise from a CPU generator seeded like a CPU
    planner's (torch's CUDA generator gives other numbers), so their plans can be compared."""
    generator = torch.Generator().manual_seed(seed)
    cpu = BiasedMppi(planner.lower.cpu(), planner.upper.cpu(), planner.config.temperature,
                     generator)
    device_sample = planner.optimizer.sample

    def sample(modes):
        controls, _ = cpu.sample([SamplingMode(m.name, m.mean.cpu(), m.std.cpu(), m.count)
                                  for m in modes])
        _, mode_index = device_sample(modes)  # the device's own mode index
        memory = controls.permute(2, 1, 0).contiguous().to(planner.device)  # [D, H, K]
        return memory.permute(2, 1, 0), mode_index
    planner.optimizer.sample = sample


@needs_cuda
@pytest.mark.parametrize("case", sorted(CASES))
def test_cuda_plans_match_cpu_plans_within_tolerance(case):
    cpu = planner_for(case)
    gpu = planner_for(case, device="cuda")
    assert gpu.device.type == "cuda" and gpu.device_resident
    seed = CASES[case][3]
    cpu.reset(seed)
    gpu.reset(seed)
    _with_cpu_noise(gpu, seed)
    _compare(cpu, gpu, _observations(case, CASES[case][2]), CUDA_TOLERANCE)


@needs_cuda
@pytest.mark.parametrize("case", ["cv", "student"])
def test_cuda_step_has_no_synchronization_before_its_one_copy(case, monkeypatch):
    """torch's sync debug mode raises at any synchronizing op (a blocking copy, .item(),
    nonzero), and torch.cuda.synchronize is refused, from the start of each step up to the
    planner's one copy of the command (after it, the deferred work may synchronize)."""
    gpu = planner_for(case, device="cuda")
    observations = _observations(case, 4)
    gpu.plan(observations[0])  # the model moved to the device, caches filled
    state = {"strict": False}
    synchronize = torch.cuda.synchronize

    def guarded_synchronize(*args, **kwargs):
        assert not state["strict"], "torch.cuda.synchronize inside the planning step"
        return synchronize(*args, **kwargs)

    def relax():
        state["strict"] = False
        torch.cuda.set_sync_debug_mode("default")

    to_host = gpu._to_host

    def copy(packed):
        relax()
        return to_host(packed)

    monkeypatch.setattr(torch.cuda, "synchronize", guarded_synchronize)
    monkeypatch.setattr(gpu, "_to_host", copy)
    try:
        for obs in observations[1:]:
            state["strict"] = True
            torch.cuda.set_sync_debug_mode("error")
            result = gpu.plan(obs)
            assert not state["strict"]  # the copy was reached
            assert result.prediction_time_ms > 0.0  # timed by events
    finally:
        relax()
    assert np.isfinite(result.total_cost)  # the evaluation, after the command, may sync
