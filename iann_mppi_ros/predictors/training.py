"""Training of the SGAN teacher and distillation of the student (pure torch, no simulator).

Both loops are deterministic for a seed: the batch order of epoch e is a permutation drawn
from ``seed + e`` and every random draw of iteration i (noise, labels, candidates) from its
own generator seeded with ``(seed, i)``, so a run resumed from a checkpoint continues exactly
as an uninterrupted one. A checkpoint (model, optimizer, iteration, loss history, best
validation state) is written every ``checkpoint_every`` iterations and at the end.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path

import torch
from torch import nn
from tqdm import tqdm

from iann_mppi_ros.core.bicycle_model import PSI, BicycleParams, V, Y, bicycle_rollout
from iann_mppi_ros.core.predictor import ModePrediction, constant_velocity
from iann_mppi_ros.core.yield_zones import YieldRule, yield_probability
from iann_mppi_ros.predictors.dataset import WindowSet
from iann_mppi_ros.predictors.sgan import SganDiscriminator, SganGenerator
from iann_mppi_ros.predictors.student import (
    StudentEncoding,
    StudentNet,
    integrate_sequence,
)

ERROR_SCALE = 0.1  # [m] errors are measured in units of 10 cm (loss ~ 1 at CV-level error)
SPEED_ERROR_WEIGHT = 0.25  # speed errors [m/s] count a quarter of position errors [m]
# The yield probability's cross-entropy [nats] beside the trajectory errors (about 1 at a CV
# level of error): a two-mode student's outcome and futures count alike.
YIELD_LABEL_WEIGHT = 1.0
# The same for the sampled candidates' counterfactual labels (probabilities, not outcomes).
COUNTERFACTUAL_YIELD_WEIGHT = 1.0


@dataclass
class TrainSettings:
    iterations: int
    batch_size: int = 128
    learning_rate: float = 2e-3
    eval_every: int = 200
    checkpoint_every: int = 200
    seed: int = 0
    stop_at: int | None = None  # stop early, as if interrupted (the checkpoint resumes it)
    # Teacher only
    variety_samples: int = 3  # k of the best-of-k variety loss
    anchor_weight: float = 1.0  # L2 on the z = 0 sample the planner uses
    adversarial_weight: float = 0.05
    # Student only
    candidates: int = 4  # sampled ego candidates per window (+ the recorded future)
    ground_truth_weight: float = 1.0


@dataclass
class TrainResult:
    history: list[dict[str, float]] = field(default_factory=list)
    best_validation: float = math.inf
    seconds: float = 0.0
    iterations: int = 0


def agents_of(windows: WindowSet, index: torch.Tensor) -> dict[str, torch.Tensor]:
    """A batch: ``agents [B, A, T, 4]`` (ego first), ``mask [B, A]`` and the targets."""
    ego_hist = windows["ego_hist"][index]
    agents = torch.cat([ego_hist[:, None], windows["veh_hist"][index]], 1)
    mask = torch.cat([torch.ones(len(index), 1, dtype=torch.bool), windows["mask"][index]], 1)
    return {"agents": agents, "mask": mask, "ego_fut": windows["ego_fut"][index],
            "veh_fut": windows["veh_fut"][index], "lane_y": windows["lane_y"][index],
            "lane_width": windows["lane_width"][index], "vehicle_mask": windows["mask"][index]}


def trajectory_error(predicted: torch.Tensor, truth: torch.Tensor) -> torch.Tensor:
    """Mean over the horizon of squared position (+ weighted speed) error, in ERROR_SCALE
    units: ``[..., H, 4]`` pairs -> ``[...]``."""
    position = ((predicted[..., :2] - truth[..., :2]) ** 2).sum(-1)
    speed = (predicted[..., V] - truth[..., V]) ** 2
    return (position + SPEED_ERROR_WEIGHT * speed).mean(-1) / ERROR_SCALE**2


def masked_mean(values: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    return (values * mask).sum() / mask.sum().clamp(min=1)


def _generator(seed: int, iteration: int) -> torch.Generator:
    return torch.Generator().manual_seed(seed * 1_000_003 + iteration)


def _batches(count: int, batch_size: int, seed: int, iteration: int) -> torch.Tensor:
    per_epoch = max(1, count // batch_size)
    epoch, offset = divmod(iteration, per_epoch)
    order = torch.randperm(count, generator=torch.Generator().manual_seed(seed + 7919 * epoch))
    return order[offset * batch_size:(offset + 1) * batch_size]


# -- teacher -----------------------------------------------------------------------------------
def teacher_rollouts(generator: SganGenerator, batch: dict[str, torch.Tensor], samples: int,
                     noise: torch.Tensor | None, dt: float,
                     ego_future: torch.Tensor | None = None) -> torch.Tensor:
    """``[B, samples, N, H, 4]`` rollouts; ``noise [B, samples, N, Z]`` (None: all z = 0)."""
    agents, mask = batch["agents"], batch["mask"]
    b, a = agents.shape[:2]
    ego_future = batch["ego_fut"] if ego_future is None else ego_future
    h, c = generator.encode_history(agents, batch["lane_y"], batch["lane_width"])

    def rep(t: torch.Tensor) -> torch.Tensor:
        return t.repeat_interleave(samples, 0)

    if noise is None:
        noise = agents.new_zeros(b, samples, a - 1, generator.config.noise)
    out = generator.rollout((rep(h), rep(c)), rep(agents), rep(mask), rep(ego_future),
                            rep(batch["lane_y"]), rep(batch["lane_width"]),
                            noise.reshape(b * samples, a - 1, -1), dt)
    return out.reshape(b, samples, *out.shape[1:])


def _discriminator_inputs(batch: dict[str, torch.Tensor], futures: torch.Tensor,
                          ) -> tuple[torch.Tensor, ...]:
    """Rows of valid vehicles: their history + ``futures [B, N, H, 4]`` and the ego's."""
    vmask = batch["vehicle_mask"]
    vehicles = torch.cat([batch["agents"][:, 1:], futures], 2)[vmask]
    ego = torch.cat([batch["agents"][:, 0], batch["ego_fut"]], 1)
    ego = ego[:, None].expand(-1, vmask.shape[1], -1, -1)[vmask]
    lane_y = batch["lane_y"][:, None].expand_as(vmask)[vmask]
    lane_width = batch["lane_width"][:, None].expand_as(vmask)[vmask]
    return vehicles, ego, lane_y, lane_width


def teacher_validation(generator: SganGenerator, windows: WindowSet, dt: float,
                       batch_size: int = 512) -> float:
    """Mean z = 0 trajectory error over the windows' vehicles (the planner's prediction)."""
    generator.eval()
    total, count = 0.0, 0
    with torch.no_grad():
        for start in range(0, len(windows), batch_size):
            index = torch.arange(start, min(start + batch_size, len(windows)))
            batch = agents_of(windows, index)
            pred = teacher_rollouts(generator, batch, 1, None, dt)[:, 0]
            err = trajectory_error(pred, batch["veh_fut"])
            total += float((err * batch["vehicle_mask"]).sum())
            count += int(batch["vehicle_mask"].sum())
    generator.train()
    return total / max(count, 1)


def train_teacher(generator: SganGenerator, discriminator: SganDiscriminator,
                  train: WindowSet, validation: WindowSet, settings: TrainSettings,
                  checkpoint: Path | None = None, log: Callable[[str], None] = print,
                  ) -> TrainResult:
    """Adversarial + best-of-k variety (+ z = 0 anchor) training of the teacher."""
    dt = train.dt
    g_opt = torch.optim.Adam(generator.parameters(), lr=settings.learning_rate)
    d_opt = torch.optim.Adam(discriminator.parameters(), lr=settings.learning_rate)
    models = {"generator": generator, "discriminator": discriminator}
    optimizers = {"generator": g_opt, "discriminator": d_opt}
    result, start_it, best_state = _resume(checkpoint, models, optimizers, log)
    bce = nn.BCEWithLogitsLoss()
    if start_it == 0:  # the untrained baseline, so a run shows what training bought
        result.history.append({"iteration": 0,
                               "validation": teacher_validation(generator, validation, dt)})
    schedule = _cosine(settings)
    begin = time.perf_counter()
    bar = tqdm(range(start_it, settings.iterations), initial=start_it,
               total=settings.iterations, desc="teacher", dynamic_ncols=True, mininterval=1.0)
    for it in bar:
        _set_lr((g_opt, d_opt), schedule(it))
        rng = _generator(settings.seed, it)
        batch = agents_of(train, _batches(len(train), settings.batch_size, settings.seed, it))
        b, n = batch["vehicle_mask"].shape
        k = settings.variety_samples
        noise = torch.randn(b, k + 1, n, generator.config.noise, generator=rng)
        noise[:, 0] = 0.0  # sample 0 is the planner's deterministic prediction
        pred = teacher_rollouts(generator, batch, k + 1, noise, dt)
        err = trajectory_error(pred, batch["veh_fut"][:, None])  # [B, k+1, N]
        vmask = batch["vehicle_mask"].float()
        variety = masked_mean(err[:, 1:].amin(1), vmask)
        anchor = masked_mean(err[:, 0], vmask)

        # Discriminator on one noisy sample per scene (real: the recorded future).
        fake = _discriminator_inputs(batch, pred[:, 1])
        real = _discriminator_inputs(batch, batch["veh_fut"])
        d_fake = discriminator(fake[0].detach(), *fake[1:])
        d_real = discriminator(*real)
        real_labels = 0.7 + 0.3 * torch.rand(d_real.shape, generator=rng)
        fake_labels = 0.3 * torch.rand(d_fake.shape, generator=rng)
        d_loss = bce(d_real, real_labels) + bce(d_fake, fake_labels)
        d_opt.zero_grad()
        d_loss.backward()
        d_opt.step()

        adversarial = bce(discriminator(*fake), torch.ones_like(d_fake))
        g_loss = (variety + settings.anchor_weight * anchor
                  + settings.adversarial_weight * adversarial)
        g_opt.zero_grad()
        g_loss.backward()
        nn.utils.clip_grad_norm_(generator.parameters(), 5.0)
        g_opt.step()
        bar.set_postfix(variety=f"{variety.item():.3f}", z0=f"{anchor.item():.3f}",
                        adv=f"{adversarial.item():.2f}", d=f"{d_loss.item():.2f}",
                        refresh=False)
        done = it + 1
        if done % settings.eval_every == 0 or done == settings.iterations:
            val = teacher_validation(generator, validation, dt)
            result.history.append({"iteration": done, "variety": variety.item(),
                                   "anchor": anchor.item(), "adversarial": adversarial.item(),
                                   "discriminator": d_loss.item(), "validation": val})
            if val < result.best_validation:
                result.best_validation = val
                best_state = {k: v.clone() for k, v in generator.state_dict().items()}
            bar.write(f"teacher it {done}: validation z=0 error {val:.4f} "
                      f"(best {result.best_validation:.4f})")
        if _checkpoint_or_pause(checkpoint, settings, done, models, optimizers, result,
                                best_state):
            bar.close()
            return result
    bar.close()
    return _finish(generator, checkpoint, settings, models, optimizers, result, best_state, begin)


# -- student -----------------------------------------------------------------------------------
def sample_ego_candidates(ego_now: torch.Tensor, count: int, horizon: int, dt: float,
                          source_y: torch.Tensor, target_y: torch.Tensor,
                          rng: torch.Generator, params: BicycleParams | None = None,
                          ) -> torch.Tensor:
    """``[B, count, H, 4]`` ego futures like the planner's samples, from ``ego_now [B, 4]``:
    half steer for a lane centre (source or target, drawn) with a Stanley law of random gain,
    half follow random linear steering ramps; all with the planner's per-step noise
    (std 0.022 rad, 0.32 m/s^2) and acceleration offsets, clamped to its bounds."""
    params = params or BicycleParams()
    b = ego_now.shape[0]
    state = ego_now[:, None].expand(b, count, 4).clone()
    toward_lane = torch.rand(b, count, generator=rng) < 0.5
    goal = torch.where(torch.rand(b, count, generator=rng) < 0.6, target_y[:, None],
                       source_y[:, None])
    gain = 0.3 + 1.2 * torch.rand(b, count, generator=rng)
    ramp_start = 0.1 * (2 * torch.rand(b, count, generator=rng) - 1)
    ramp_slope = 0.2 * (2 * torch.rand(b, count, generator=rng) - 1)
    accel_offset = 0.5 * (2 * torch.rand(b, count, generator=rng) - 1)
    steer_noise = 0.022 * torch.randn(b, count, horizon, generator=rng)
    accel_noise = 0.32 * torch.randn(b, count, horizon, generator=rng)
    out = []
    for t in range(horizon):
        stanley = -state[..., PSI] + torch.atan2(gain * (goal - state[..., Y]),
                                                 1.0 + state[..., V])
        ramp = ramp_start + ramp_slope * t / max(horizon - 1, 1)
        steer = torch.where(toward_lane, stanley, ramp) + steer_noise[..., t]
        accel = accel_offset + accel_noise[..., t]
        control = torch.stack([steer.clamp(-0.1, 0.1), accel.clamp(-0.5, 0.5)], -1)
        state = bicycle_rollout(state, control[..., None, :], dt, params)[..., 0, :]
        out.append(state)
    return torch.stack(out, 2)


def repeat_encoding(encoding: StudentEncoding, times: int) -> StudentEncoding:
    def rep(t: torch.Tensor) -> torch.Tensor:
        return t.repeat_interleave(times, 0)
    return StudentEncoding(rep(encoding.context), rep(encoding.now), rep(encoding.pair),
                           rep(encoding.pair_valid), encoding.dt)


@dataclass
class DistillationSet:
    """Windows plus, per window, ``candidates [W, C, H, 4]`` (index 0 = the recorded ego
    future) and the teacher's z = 0 predictions for them ``teacher [W, C, N, H, 4]``; and,
    where the simulator's yield rule is known, ``candidate_yield [W, C, N]``, each vehicle's
    probability of yielding under each candidate (:func:`counterfactual_yield_labels`, -1
    where unknown)."""

    windows: WindowSet
    candidates: torch.Tensor
    teacher: torch.Tensor
    candidate_yield: torch.Tensor | None = None


def counterfactual_yield_labels(windows: WindowSet, candidates: torch.Tensor,
                                rules: Mapping[int, YieldRule],
                                chunk: int = 8192) -> torch.Tensor:
    """``[W, C, N]``: the probability that each slot's vehicle yields during the horizon if the
    ego drove candidate c, by the simulator's own rule for the window's behavior (``rules``,
    by ``BEHAVIOR_IDS``; a window of another behavior, a padded slot or one without a yield
    label is -1). The recorded future is the only one whose outcome was drawn; for the others
    this is the label a re-simulation of the window many times would converge to, with the
    yield draws integrated out (:func:`~iann_mppi_ros.core.yield_zones.yield_probability`).
    Decision times are the present and the first H - 1 future states (``dataset.yield_labels``);
    each vehicle follows its recorded future where it did not yield there, and constant
    velocity from its present state where it did (its future without a yield is not known)."""
    w, c, h, _ = candidates.shape
    n = windows["veh_fut"].shape[1]
    out = torch.full((w, c, n), -1.0)
    dt = windows.dt
    for start in range(0, w, chunk):
        rows = slice(start, min(start + chunk, w))
        ego_now = windows["ego_hist"][rows, -1]
        ego_path = torch.cat([ego_now[:, None, None].expand(-1, c, 1, 4),
                              candidates[rows, :, :h - 1]], 2)  # [B, C, H, 4]
        now = windows["veh_hist"][rows, :, -1]  # [B, N, 4]
        constant = torch.cat([now[:, :, None], constant_velocity(now, h - 1, dt)], 2)
        recorded = torch.cat([now[:, :, None], windows["veh_fut"][rows, :, :h - 1]], 2)
        label = windows["veh_yield"][rows]
        now_label = windows["veh_yield_now"][rows]
        paths = torch.where((label == 1)[..., None, None], constant, recorded)  # [B, N, H, 4]
        lengths = windows["veh_size"][rows, :, 0]
        lane_width = windows["lane_width"][rows]
        behavior = windows["behavior"][rows]
        block = out[rows]
        for behavior_id, rule in rules.items():
            pick = behavior == behavior_id
            if not pick.any():
                continue
            probability = yield_probability(
                rule, ego_path[pick], paths[pick].transpose(1, 2)[:, None],
                lengths[pick][:, None, None], lane_width[pick][:, None, None, None],
                now_label[pick][:, None])
            known = (windows["mask"][rows][pick] & (label[pick] >= 0) & (now_label[pick] >= 0))
            block[pick] = torch.where(known[:, None], probability.to(block.dtype),
                                      torch.full_like(probability, -1.0))
        out[rows] = block
    return out


def build_distillation_set(generator: SganGenerator, windows: WindowSet, candidates: int,
                           seed: int, batch_size: int = 256,
                           progress: bool = True) -> DistillationSet:
    """Teacher rollouts on the windows' real histories for the recorded and sampled futures."""
    generator.eval()
    horizon = windows["ego_fut"].shape[1]
    all_candidates, all_teacher = [], []
    starts = range(0, len(windows), batch_size)
    with torch.no_grad():
        for chunk, start in enumerate(tqdm(starts, desc="teacher targets", disable=not progress,
                                           dynamic_ncols=True, mininterval=1.0)):
            index = torch.arange(start, min(start + batch_size, len(windows)))
            batch = agents_of(windows, index)
            lane_width = batch["lane_width"]
            target_y = batch["lane_y"]
            # Two-lane merge roads: the source lane is the neighbour on the ego's side.
            side = torch.sign(batch["agents"][:, 0, -1, Y] - target_y)
            source_y = target_y + torch.where(side == 0, -torch.ones_like(side), side) * lane_width
            sampled = sample_ego_candidates(batch["agents"][:, 0, -1], candidates, horizon,
                                            windows.dt, source_y, target_y,
                                            _generator(seed, 10_000_000 + chunk))
            futures = torch.cat([batch["ego_fut"][:, None], sampled], 1)  # [B, C+1, H, 4]
            c = futures.shape[1]
            teacher = torch.stack([
                teacher_rollouts(generator, batch, 1, None, windows.dt, futures[:, j])[:, 0]
                for j in range(c)], 1)
            all_candidates.append(futures)
            all_teacher.append(teacher)
    generator.train()
    return DistillationSet(windows, torch.cat(all_candidates), torch.cat(all_teacher))


def _candidate_inputs(student: StudentNet, data: DistillationSet, index: torch.Tensor,
                      ) -> tuple[tuple[StudentEncoding, torch.Tensor, torch.Tensor], int, dict]:
    """The decoder's inputs for every candidate of the windows ``index`` (the encoding and
    the ego's state repeated per candidate, the ``[B C, H, 4]`` candidates), C and the
    windows' agent batch."""
    batch = agents_of(data.windows, index)
    encoding = student.encode(batch["agents"], batch["mask"], batch["lane_y"],
                              batch["lane_width"], data.windows.dt)
    futures = data.candidates[index]
    b, c, h, _ = futures.shape
    inputs = (repeat_encoding(encoding, c), batch["agents"][:, 0, -1].repeat_interleave(c, 0),
              futures.reshape(b * c, h, 4))
    return inputs, c, batch


def student_candidate_predictions(student: StudentNet, data: DistillationSet,
                                  index: torch.Tensor) -> tuple[torch.Tensor, dict]:
    """The student's predictions for every candidate of the windows ``index``:
    ``[B, C, N, H, 4]``, and the windows' agent batch."""
    inputs, c, batch = _candidate_inputs(student, data, index)
    pred = student.decode(*inputs)
    return pred.reshape(-1, c, *pred.shape[1:]), batch


def student_candidate_modes(student: StudentNet, data: DistillationSet, index: torch.Tensor,
                            ) -> tuple[torch.Tensor, torch.Tensor, dict]:
    """A two-mode student's ``yield_probability [B, C, N]`` and mode-major ``futures [B, C,
    2 N, H, 4]`` for every candidate of the windows ``index``, and the agent batch."""
    inputs, c, batch = _candidate_inputs(student, data, index)
    probability, modes = student.decode_modes(*inputs)
    return (probability.reshape(-1, c, probability.shape[1]),
            modes.reshape(-1, c, *modes.shape[1:]), batch)


def two_mode_losses(student: StudentNet, data: DistillationSet, index: torch.Tensor,
                    ground_truth_weight: float) -> tuple[torch.Tensor, torch.Tensor]:
    """A two-mode student's (distillation, ground truth) losses. Distillation: the modes'
    expectation against the teacher on every candidate (the teacher predicts one future, its
    mean). Ground truth, on the recorded candidate: where the simulator labelled the outcome
    (``veh_yield``), that mode's future against the truth plus the yield probability's
    cross-entropy; where it is unknown (bags, real traffic), the nearer mode's error (the
    probability then learns nothing)."""
    probability, modes, batch = student_candidate_modes(student, data, index)
    b, c, n = probability.shape
    vmask = batch["vehicle_mask"]
    expectation = ModePrediction(probability.flatten(0, 1), modes.flatten(0, 1)).expectation()
    distill = masked_mean(trajectory_error(expectation.reshape(b, c, n, *modes.shape[3:]),
                                           data.teacher[index]).mean(1), vmask.float())
    truth = batch["veh_fut"]
    under_yield = trajectory_error(modes[:, 0, :n], truth)
    no_yield = trajectory_error(modes[:, 0, n:], truth)
    label = data.windows["veh_yield"][index].long()
    known = vmask & (label >= 0)
    per_vehicle = torch.where(known, torch.where(label == 1, under_yield, no_yield),
                              torch.minimum(under_yield, no_yield))
    loss = ground_truth_weight * masked_mean(per_vehicle, vmask.float())
    if known.any():
        p = probability[:, 0][known].clamp(1e-6, 1.0 - 1e-6)
        loss = loss + YIELD_LABEL_WEIGHT * nn.functional.binary_cross_entropy(
            p, label[known].float())
    if data.candidate_yield is not None:  # the sampled candidates: what a push would draw
        soft = data.candidate_yield[index][:, 1:]
        sampled_known = (soft >= 0) & vmask[:, None]
        if sampled_known.any():
            p = probability[:, 1:][sampled_known].clamp(1e-6, 1.0 - 1e-6)
            loss = loss + COUNTERFACTUAL_YIELD_WEIGHT * nn.functional.binary_cross_entropy(
                p, soft[sampled_known])
    return distill, loss


def student_losses(student: StudentNet, data: DistillationSet, index: torch.Tensor,
                   ground_truth_weight: float) -> tuple[torch.Tensor, torch.Tensor]:
    """(distillation loss over all candidates, ground-truth loss on the recorded future);
    a two-mode student's are :func:`two_mode_losses`."""
    if student.config.modes == 2:
        return two_mode_losses(student, data, index, ground_truth_weight)
    pred, batch = student_candidate_predictions(student, data, index)
    vmask = batch["vehicle_mask"].float()
    distill = masked_mean(trajectory_error(pred, data.teacher[index]).mean(1), vmask)
    truth = masked_mean(trajectory_error(pred[:, 0], batch["veh_fut"]), vmask)
    return distill, ground_truth_weight * truth


def student_validation(student: StudentNet, data: DistillationSet,
                       batch_size: int = 512) -> tuple[float, float]:
    student.eval()
    totals = [0.0, 0.0]
    batches = 0
    with torch.no_grad():
        for start in range(0, len(data.windows), batch_size):
            index = torch.arange(start, min(start + batch_size, len(data.windows)))
            distill, truth = student_losses(student, data, index, 1.0)
            totals[0] += float(distill) * len(index)
            totals[1] += float(truth) * len(index)
            batches += len(index)
    student.train()
    return totals[0] / max(batches, 1), totals[1] / max(batches, 1)


@dataclass(frozen=True)
class CandidateResponse:
    """How much a vehicle's predicted future depends on the ego's candidate, in the data's own
    scenes: per (window, real vehicle), the spread (standard deviation over the window's
    candidates) of the predicted final x [m], for the teacher's targets and for the student.
    The probes of ``evaluation`` build one scene by hand; this is the in-distribution check."""

    pairs: int
    teacher_median: float
    student_median: float
    teacher_q90: float
    student_q90: float
    threshold: float  # [m] a "responsive" vehicle: teacher spread above this
    responsive_share: float
    responsive_teacher_median: float
    responsive_student_median: float
    correlation: float  # Pearson, teacher vs student spread over all pairs


def final_x_spread(predictions: torch.Tensor) -> torch.Tensor:
    """``[W, C, N, H, 4]`` -> ``[W, N]``: std over the C candidates of the final x."""
    return predictions[..., -1, 0].std(dim=1)


def candidate_response(student: StudentNet, data: DistillationSet, threshold: float = 0.2,
                       batch_size: int = 512) -> CandidateResponse:
    """:class:`CandidateResponse` of ``student`` against ``data``'s teacher targets."""
    student.eval()
    teacher_spread, student_spread = [], []
    with torch.no_grad():
        for start in range(0, len(data.windows), batch_size):
            index = torch.arange(start, min(start + batch_size, len(data.windows)))
            pred, batch = student_candidate_predictions(student, data, index)
            real = batch["vehicle_mask"].bool()
            teacher_spread.append(final_x_spread(data.teacher[index])[real])
            student_spread.append(final_x_spread(pred)[real])
    student.train()
    t, s = torch.cat(teacher_spread), torch.cat(student_spread)
    if t.numel() < 2:
        raise ValueError(f"candidate_response needs at least 2 vehicle-windows, got {t.numel()}")
    big = t > threshold
    def median(x: torch.Tensor) -> float:
        return float(x.median()) if x.numel() else float("nan")
    return CandidateResponse(
        pairs=int(t.numel()), teacher_median=median(t), student_median=median(s),
        teacher_q90=float(t.quantile(0.9)), student_q90=float(s.quantile(0.9)),
        threshold=threshold, responsive_share=float(big.float().mean()),
        responsive_teacher_median=median(t[big]), responsive_student_median=median(s[big]),
        correlation=float(torch.corrcoef(torch.stack([t, s]))[0, 1]))


def train_student(student: StudentNet, train: DistillationSet, validation: DistillationSet,
                  settings: TrainSettings, checkpoint: Path | None = None,
                  log: Callable[[str], None] = print) -> TrainResult:
    """Distillation: regress the teacher on all candidates and the truth on the recorded one;
    model selection on the validation sum of both."""
    opt = torch.optim.Adam(student.parameters(), lr=settings.learning_rate)
    models, optimizers = {"student": student}, {"student": opt}
    result, start_it, best_state = _resume(checkpoint, models, optimizers, log)
    if start_it == 0:
        val_distill, val_truth = student_validation(student, validation)
        result.history.append({"iteration": 0, "validation_distill": val_distill,
                               "validation_truth": val_truth,
                               "validation": val_distill + val_truth})
    schedule = _cosine(settings)
    begin = time.perf_counter()
    bar = tqdm(range(start_it, settings.iterations), initial=start_it,
               total=settings.iterations, desc="student", dynamic_ncols=True, mininterval=1.0)
    for it in bar:
        _set_lr((opt,), schedule(it))
        index = _batches(len(train.windows), settings.batch_size, settings.seed, it)
        distill, truth = student_losses(student, train, index, settings.ground_truth_weight)
        loss = distill + truth
        opt.zero_grad()
        loss.backward()
        nn.utils.clip_grad_norm_(student.parameters(), 5.0)
        opt.step()
        bar.set_postfix(distill=f"{distill.item():.3f}", truth=f"{truth.item():.3f}",
                        refresh=False)
        done = it + 1
        if done % settings.eval_every == 0 or done == settings.iterations:
            val_distill, val_truth = student_validation(student, validation)
            val = val_distill + val_truth
            result.history.append({"iteration": done, "distill": distill.item(),
                                   "truth": truth.item(), "validation_distill": val_distill,
                                   "validation_truth": val_truth, "validation": val})
            if val < result.best_validation:
                result.best_validation = val
                best_state = {k: v.clone() for k, v in student.state_dict().items()}
            bar.write(f"student it {done}: validation distill {val_distill:.4f} truth "
                      f"{val_truth:.4f} (best sum {result.best_validation:.4f})")
        if _checkpoint_or_pause(checkpoint, settings, done, models, optimizers, result,
                                best_state):
            bar.close()
            return result
    bar.close()
    return _finish(student, checkpoint, settings, models, optimizers, result, best_state, begin)


# -- stochastic student (noise pathway) ------------------------------------------------------
def trajectory_features(states: torch.Tensor) -> torch.Tensor:
    """``[..., H, 4]`` -> ``[..., 3 H]``: positions and speed in the units of
    :func:`trajectory_error` (ERROR_SCALE, speed weighted by sqrt(SPEED_ERROR_WEIGHT)), so a
    Euclidean distance between two rows is the error that loss measures."""
    scaled = torch.cat([states[..., :2],
                        math.sqrt(SPEED_ERROR_WEIGHT) * states[..., V, None]], -1)
    return (scaled / ERROR_SCALE).flatten(-2)


def energy_score(samples: torch.Tensor, truth: torch.Tensor) -> torch.Tensor:
    """Energy score ``E|X - y| - E|X - X'| / 2`` (a strictly proper scoring rule: its expectation
    is lowest when the samples' distribution is the truth's) of ``samples [S, ..., D]`` against
    ``truth [..., D]``: ``[...]``. The second term over the S (S - 1) distinct pairs (unbiased)."""
    count = samples.shape[0]
    if count < 2:
        raise ValueError("the energy score needs at least 2 samples")
    eps = 1e-6  # the norm's gradient at 0
    to_truth = ((samples - truth[None]) ** 2).sum(-1).add(eps).sqrt().mean(0)
    diff = samples[:, None] - samples[None]
    between = (diff**2).sum(-1).add(eps).sqrt().sum((0, 1)) - count * math.sqrt(eps)
    return to_truth - 0.5 * between / (count * (count - 1))


@dataclass
class NoiseTrainingSet:
    """What the frozen deterministic part computes for the recorded ego futures, once: the
    head's pre-activation ``pre [W, N, hidden]``, ``now [W, N, 4]``, the truth ``[W, N, H, 4]``
    and the vehicle mask ``[W, N]``."""

    pre: torch.Tensor
    now: torch.Tensor
    truth: torch.Tensor
    mask: torch.Tensor
    dt: float


def noise_training_set(student: StudentNet, windows: WindowSet,
                       batch_size: int = 1024) -> NoiseTrainingSet:
    pres, nows = [], []
    with torch.no_grad():
        for start in range(0, len(windows), batch_size):
            batch = agents_of(windows, torch.arange(start, min(start + batch_size,
                                                                len(windows))))
            encoding = student.encode(batch["agents"], batch["mask"], batch["lane_y"],
                                      batch["lane_width"], windows.dt)
            pres.append(student.head_input(encoding, batch["agents"][:, 0, -1],
                                           batch["ego_fut"]))
            nows.append(encoding.now)
    return NoiseTrainingSet(torch.cat(pres), torch.cat(nows), windows["veh_fut"],
                            windows["mask"], windows.dt)


def scenario_futures(student: StudentNet, data: NoiseTrainingSet, index: torch.Tensor,
                     noise: torch.Tensor) -> torch.Tensor:
    """``noise [S, B, N, Z]`` for the windows ``index`` -> futures ``[S, B, N, H, 4]``."""
    pre, now = data.pre[index], data.now[index]
    out = student.scenario_outputs(pre, noise)  # [S, B, N, 3H]
    s, b, n = out.shape[:3]
    horizon = student.config.horizon
    flat = out.permute(1, 0, 2, 3).reshape(b, s * n, horizon, 3)
    futures = integrate_sequence(now.repeat(1, s, 1), flat, data.dt)  # [B, S*N, H, 4]
    return futures.reshape(b, s, n, horizon, 4).transpose(0, 1)


def noise_loss(student: StudentNet, data: NoiseTrainingSet, index: torch.Tensor,
               samples: int, rng: torch.Generator) -> torch.Tensor:
    """Mean energy score over the real vehicles of the windows ``index``."""
    b, n = len(index), data.mask.shape[1]
    noise = torch.randn(samples, b, n, student.config.noise, generator=rng)
    futures = scenario_futures(student, data, index, noise)
    score = energy_score(trajectory_features(futures), trajectory_features(data.truth[index]))
    return masked_mean(score, data.mask[index].float())


def train_student_noise(student: StudentNet, train: NoiseTrainingSet,
                        validation: NoiseTrainingSet, settings: TrainSettings,
                        samples: int = 8, log: Callable[[str], None] = print) -> TrainResult:
    """Fit the noise pathway of a stochastic student (``StudentConfig.noise > 0``) whose
    deterministic part is frozen: the energy score of its S futures against the recorded
    truth (the simulator's own draws of yield / no-yield), on the recorded ego futures. Only
    ``noise_parameters`` change, so the zero-noise future stays the deterministic student's.
    Model selection on the validation energy score (fixed noise, seed 1)."""
    params = student.noise_parameters()
    if not params:
        raise ValueError("train_student_noise needs a student with StudentConfig.noise > 0")
    frozen = {name: p.detach().clone() for name, p in student.named_parameters()
              if all(p is not q for q in params)}
    for p in student.parameters():
        p.requires_grad_(False)
    for p in params:
        p.requires_grad_(True)
    opt = torch.optim.Adam(params, lr=settings.learning_rate)
    result = TrainResult()
    val_rng = _generator(settings.seed + 1, 0)
    val_index = torch.arange(len(validation.pre))
    val_noise = torch.randn(samples, len(val_index), validation.mask.shape[1],
                            student.config.noise, generator=val_rng)

    def validate() -> float:
        with torch.no_grad():
            futures = scenario_futures(student, validation, val_index, val_noise)
            score = energy_score(trajectory_features(futures),
                                 trajectory_features(validation.truth))
            return float(masked_mean(score, validation.mask.float()))

    result.history.append({"iteration": 0, "validation": validate()})
    best_state = {k: v.clone() for k, v in student.state_dict().items()}
    result.best_validation = result.history[0]["validation"]
    schedule = _cosine(settings)
    begin = time.perf_counter()
    for it in range(settings.iterations):
        _set_lr((opt,), schedule(it))
        index = _batches(len(train.pre), settings.batch_size, settings.seed, it)
        loss = noise_loss(student, train, index, samples, _generator(settings.seed, it))
        opt.zero_grad()
        loss.backward()
        nn.utils.clip_grad_norm_(params, 5.0)
        opt.step()
        done = it + 1
        if done % settings.eval_every == 0 or done == settings.iterations:
            val = validate()
            result.history.append({"iteration": done, "energy_score": loss.item(),
                                   "validation": val})
            if val < result.best_validation:
                result.best_validation = val
                best_state = {k: v.clone() for k, v in student.state_dict().items()}
            log(f"noise it {done}: train energy score {loss.item():.4f}, validation {val:.4f} "
                f"(best {result.best_validation:.4f})")
    student.load_state_dict(best_state)
    for name, p in student.named_parameters():
        p.requires_grad_(True)
        if name in frozen and not torch.equal(p.detach(), frozen[name]):
            raise RuntimeError(f"the frozen parameter {name} changed")  # a bug, never data
    result.seconds = time.perf_counter() - begin
    result.iterations = settings.iterations
    return result


# -- shared ------------------------------------------------------------------------------------
def _cosine(settings: TrainSettings) -> Callable[[int], float]:
    """Cosine decay to 5 % of the learning rate (a function of the iteration only, so a
    resumed run follows the same schedule)."""
    def lr(it: int) -> float:
        progress = min(it / max(settings.iterations, 1), 1.0)
        return settings.learning_rate * (0.05 + 0.95 * 0.5 * (1 + math.cos(math.pi * progress)))
    return lr


def _set_lr(optimizers: tuple[torch.optim.Optimizer, ...], lr: float) -> None:
    for opt in optimizers:
        for group in opt.param_groups:
            group["lr"] = lr



def _checkpoint_or_pause(checkpoint, settings, done: int, models, optimizers, result,
                         best_state) -> bool:
    """Save at the checkpoint interval and at the end; True when ``settings.stop_at`` is
    reached (training pauses there, resumable from the checkpoint)."""
    if checkpoint is not None and (done % settings.checkpoint_every == 0
                                   or done == settings.iterations):
        result.iterations = done
        _save(checkpoint, models, optimizers, result, best_state)
    if settings.stop_at is not None and done >= settings.stop_at:
        result.iterations = done
        if checkpoint is not None:
            _save(checkpoint, models, optimizers, result, best_state)
        return True
    return False


def _finish(model, checkpoint, settings, models, optimizers, result, best_state,
            begin: float):
    """End of training: account the time, keep the best-validation weights, save."""
    result.seconds += time.perf_counter() - begin
    result.iterations = settings.iterations
    if best_state is not None:
        model.load_state_dict(best_state)
    if checkpoint is not None:
        _save(checkpoint, models, optimizers, result, best_state)
    return result

def _save(path: Path, models: dict[str, nn.Module], optimizers: dict[str, torch.optim.Optimizer],
          result: TrainResult, best_state: dict | None) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(".tmp")
    torch.save({
        "models": {k: m.state_dict() for k, m in models.items()},
        "optimizers": {k: o.state_dict() for k, o in optimizers.items()},
        "iteration": result.iterations,
        "history": result.history,
        "best_validation": result.best_validation,
        "seconds": result.seconds,
        "best_state": best_state,
    }, tmp)
    tmp.replace(path)  # never leave a half-written checkpoint behind


def _resume(path: Path | None, models: dict[str, nn.Module],
            optimizers: dict[str, torch.optim.Optimizer], log: Callable[[str], None],
            ) -> tuple[TrainResult, int, dict | None]:
    if path is None or not path.exists():
        return TrainResult(), 0, None
    blob = torch.load(path, weights_only=True)
    for k, m in models.items():
        m.load_state_dict(blob["models"][k])
    for k, o in optimizers.items():
        o.load_state_dict(blob["optimizers"][k])
    result = TrainResult(history=list(blob["history"]),
                         best_validation=float(blob["best_validation"]),
                         seconds=float(blob["seconds"]), iterations=int(blob["iteration"]))
    log(f"resuming {path.name} at iteration {result.iterations}")
    return result, result.iterations, blob["best_state"]
