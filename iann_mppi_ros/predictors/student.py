"""Student-SGAN: a one-shot joint predictor distilled from the SGAN teacher.

Two parts, split where the planner's work splits:

1. ``encode`` (once per planning step, shared by all K candidates): an LSTM encoder per agent
   over the observed history, a pooling over the other agents (ego included) at the current
   time, and the vehicle's own state give a context per vehicle, already projected into the
   first hidden layer; the vehicles' relative kinematics to each other are projected too.
2. ``decode`` (per candidate, all K x N at once, no recurrence): the ego's *whole* candidate
   future, seen from each vehicle (ego position minus the vehicle's constant-velocity
   extrapolation at every step, plus the ego's heading and speed), is added to that hidden
   layer; a second layer, a max-pooled vehicle-to-vehicle interaction layer (so a vehicle
   behind one that yields can brake too) and a head output every vehicle's accelerations,
   yaw rates and lateral corrections for all H_pred steps, integrated kinematically.

Two-mode student (``StudentConfig.modes = 2``; beyond the paper): a driver either yields to the
ego or it does not, and a single future averages the two. A second output layer beside the
head's last one reads the same hidden layer and gives, per (candidate, vehicle), the future
under a yield and the logit of the yield probability; the head's own last layer gives the
future under no yield. ``decode_modes`` returns both futures and the probability
(``core.predictor.ModePrediction``); ``decode`` their expectation, the single future a
single-future planner scores. It is fine-tuned from a trained single-mode student
(``two_mode_student``, ``training.train_two_mode_student``) on the simulator's yield labels.

So the interaction with the ego's future is learned by a feed-forward map, not obtained by
rolling a one-step model: this is not the teacher with fewer steps. Training
(``training.py``) regresses the teacher's z = 0 rollouts on real histories with sampled ego
candidates, plus the recorded futures.

Stochastic student (``StudentConfig.noise > 0``): S futures per (candidate,
vehicle) from a noise vector ``z ~ N(0, I)`` per (scenario, vehicle), shared by all K
candidates (common random numbers: every candidate is scored against the same S intentions
of the drivers). The noise enters at the head's hidden layer, after everything that does not
depend on it, so the K x N encoder-to-head work is done once and only the head's last layer
and the integration run S times: ``relu(a + g(a) * W_z z)`` with ``a`` the deterministic
pre-activation and ``g = softplus(W_g relu(a) + b_g)`` a per-candidate, per-vehicle gain (the
spread can grow where the ego's candidate makes the driver's reaction uncertain). ``W_z z``
is 0 at z = 0, so the zero-noise future is the deterministic student's (to float rounding:
the scenario path multiplies in another layout; a planner with one sample uses ``decode``
itself), and the deterministic weights stay frozen while the noise pathway trains
(``train_student_noise``).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import torch
from torch import nn

from iann_mppi_ros.core.bicycle_model import PSI, V, X, Y
from iann_mppi_ros.core.predictor import (
    ModePrediction,
    PredictionContext,
    PredictorCapabilities,
    constant_velocity,
)
from iann_mppi_ros.predictors.features import (
    HEADING_SCALE,
    HISTORY_STEPS,
    POSITION_SCALE,
    SAMPLE_PERIOD_S,
    SPEED_SCALE,
    relative_kinematics,
)
from iann_mppi_ros.predictors.sgan import (
    ACCEL_SCALE,
    LATERAL_SCALE,
    YAW_RATE_SCALE,
    AgentEncoder,
    ModuleOnDevice,
    SocialPooling,
    agent_features,
    context_tensors,
)

# The vehicle-major form of the head's input (StudentNet._head_input_by_vehicle) reads the
# first layer's operand transposed; below this many rows the BLAS takes its small-matrix
# paths, which round a transposed operand differently (seen for 2 - 7 rows), so smaller
# batches (the executed plan alone: N rows) keep the candidate-major form and its numbers.
VEHICLE_MAJOR_MIN_ROWS = 64
# Planning's decode goes through the candidates in chunks of about this many (candidate,
# vehicle) rows: a chunk's widest array ([rows, hidden + interaction] float32, 0.8 MB) and the
# layers' others stay in a core's L2 (2 MB on the project's machine) from layer to layer; the
# whole K = 1500, N = 5 batch (2.9 MB for that array alone) went through L3, which other jobs
# share (BENCHMARKS.md, "Student step speed-ups": chunked decode). At least
# 2 x VEHICLE_MAJOR_MIN_ROWS, so every chunk has the rows the vehicle-major form needs to give
# the candidate-major numbers.
DECODE_CHUNK_ROWS = 2048


@dataclass(frozen=True)
class StudentConfig:
    horizon: int = 8
    embed: int = 16
    encoder_hidden: int = 32
    pool_hidden: int = 32
    pool_out: int = 32
    hidden: int = 64
    interaction: int = 32
    noise: int = 0  # size of z (0: the deterministic student)
    modes: int = 1  # 1: one future; 2: futures under yield and under no yield + P(yield)

    def __post_init__(self) -> None:
        if self.modes not in (1, 2):
            raise ValueError(f"modes must be 1 or 2, got {self.modes}")
        if self.modes == 2 and self.noise > 0:
            raise ValueError("a two-mode student has no noise pathway (noise must be 0)")

    def as_dict(self) -> dict[str, int]:
        return asdict(self)


@dataclass
class StudentEncoding:
    """The per-planning-step part, computed once: ``context [B, N, hidden]`` (first-layer
    pre-activation from the history), ``now [B, N, 4]``, ``pair [B, N, N, I]`` (projected
    vehicle-to-vehicle kinematics), ``pair_valid [B, N, N]``, ``dt``."""

    context: torch.Tensor
    now: torch.Tensor
    pair: torch.Tensor
    pair_valid: torch.Tensor
    dt: float


class StudentNet(nn.Module):
    def __init__(self, config: StudentConfig | None = None) -> None:
        super().__init__()
        self.config = config = config or StudentConfig()
        self.encoder = AgentEncoder(config.embed, config.encoder_hidden)
        self.pool = SocialPooling(config.embed, config.encoder_hidden, config.pool_hidden,
                                  config.pool_out)
        self.from_history = nn.Linear(config.encoder_hidden + config.pool_out + 3, config.hidden)
        self.from_ego = nn.Linear(4 * (config.horizon + 1), config.hidden, bias=False)
        self.layer2 = nn.Linear(config.hidden, config.hidden)
        self.pair_from_vehicle = nn.Linear(config.hidden, config.interaction)
        self.pair_from_kinematics = nn.Linear(4, config.interaction, bias=False)
        self.head = nn.Sequential(
            nn.Linear(config.hidden + config.interaction, config.hidden), nn.ReLU(),
            nn.Linear(config.hidden, 3 * config.horizon))
        if config.modes == 2:
            # The yield future's 3 H outputs and the yield logit, beside head[2] (no yield).
            self.mode_head = nn.Linear(config.hidden, 3 * config.horizon + 1)
        if config.noise > 0:
            # No bias: z = 0 adds exactly nothing to the head's pre-activation.
            self.noise_in = nn.Linear(config.noise, config.hidden, bias=False)
            self.noise_gain = nn.Linear(config.hidden, config.hidden)
            nn.init.normal_(self.noise_in.weight, std=0.1)
            nn.init.zeros_(self.noise_gain.weight)
            nn.init.constant_(self.noise_gain.bias, -2.0)  # softplus(-2) = 0.13: small at first

    def noise_parameters(self) -> list[nn.Parameter]:
        """The noise pathway's parameters (empty for a deterministic student)."""
        if self.config.noise == 0:
            return []
        return [*self.noise_in.parameters(), *self.noise_gain.parameters()]

    def encode(self, agents: torch.Tensor, agent_mask: torch.Tensor, lane_y: torch.Tensor,
               lane_width: torch.Tensor, dt: float) -> StudentEncoding:
        """``agents [B, A, T, 4]`` (ego first), ``agent_mask [B, A]``."""
        h, _ = self.encoder.encode(agent_features(agents, lane_y, lane_width))
        now = agents[:, :, -1]
        vehicles = now[:, 1:]
        n = vehicles.shape[1]
        not_self = ~torch.eye(n, dtype=torch.bool, device=agents.device)
        valid = agent_mask[:, None, :].expand(-1, n, -1).clone()
        valid[:, :, 1:] &= not_self
        pooled = self.pool(vehicles, now, h, valid)
        own = torch.stack([vehicles[..., V] / SPEED_SCALE, vehicles[..., PSI] / HEADING_SCALE,
                           (vehicles[..., Y] - lane_y[:, None]) / lane_width[:, None]], -1)
        context = self.from_history(torch.cat([h[:, 1:], pooled, own], -1))
        pair = self.pair_from_kinematics(relative_kinematics(vehicles[:, :, None],
                                                             vehicles[:, None]))
        pair_valid = agent_mask[:, None, 1:] & agent_mask[:, 1:, None] & not_self
        return StudentEncoding(context, vehicles, pair, pair_valid, dt)

    def head_input(self, encoding: StudentEncoding, ego_now: torch.Tensor,
                   ego_future: torch.Tensor) -> torch.Tensor:
        """The head's hidden-layer pre-activation ``[K, N, hidden]``: everything of a
        candidate's prediction before the noise can enter (``ego_now [B, 4]``, ``ego_future
        [K, H, 4]``; B = K, or B = 1 shared by all K).

        With one encoding for all K, no autograd and at least ``VEHICLE_MAJOR_MIN_ROWS``
        (candidate, vehicle) rows (planning's sample batch) it is computed vehicle-major and
        returned as a ``[K, N, hidden]`` view of ``[N, K, hidden]`` memory (see
        :meth:`_head_input_by_vehicle`); otherwise (training, the executed plan alone)
        candidate-major. Both give every element the same number."""
        now = encoding.now
        cv, ego_path = self._paths(encoding, ego_now, ego_future)
        if _by_vehicle(encoding, ego_future):
            return self._head_input_by_vehicle(encoding, cv[0], ego_path).transpose(0, 1)
        ego_rel = torch.cat([
            (ego_path[:, None, :, :2] - cv[..., :2]) / POSITION_SCALE,
            (ego_path[:, None, :, PSI, None] / HEADING_SCALE).expand(-1, now.shape[1], -1, -1),
            (ego_path[:, None, :, V, None] / SPEED_SCALE).expand(-1, now.shape[1], -1, -1),
        ], -1)  # [K, N, H+1, 4]
        k, n = ego_rel.shape[0], ego_rel.shape[1]
        # relu(context + W x): the sum formed in W x's fresh memory, rectified in place (the
        # same numbers, two fewer [K, N, hidden] arrays).
        hidden = self.from_ego(ego_rel.reshape(k, n, -1))
        hidden += encoding.context
        hidden = self.layer2(hidden.relu_()).relu_()  # [K, N, hidden]
        interaction = pair_interaction(encoding, self.pair_from_vehicle(hidden))
        return self.head[0](torch.cat([hidden, interaction], -1))

    def _paths(self, encoding: StudentEncoding, ego_now: torch.Tensor,
               ego_future: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """The paths the head input compares, from now: each vehicle's constant-velocity one
        ``[B, N, H+1, 4]`` and the ego's candidates ``[K, H+1, 4]``."""
        cfg = self.config
        now, horizon = encoding.now, ego_future.shape[1]
        if horizon != cfg.horizon:
            raise ValueError(f"the student predicts {cfg.horizon} steps, got a {horizon}-step "
                             "ego future")
        cv = constant_velocity(now, horizon, encoding.dt)  # [B, N, H, 4]
        cv = torch.cat([now[:, :, None], cv], 2)
        ego_path = torch.cat([ego_now.expand(ego_future.shape[0], 4)[:, None], ego_future], 1)
        return cv, ego_path

    def _head_input_by_vehicle(self, encoding: StudentEncoding, cv: torch.Tensor,
                               ego_path: torch.Tensor) -> torch.Tensor:
        """:meth:`head_input` for one encoding shared by all K, vehicle-major: ``cv [N, H+1,
        4]`` (each vehicle's constant-velocity path from now), ``ego_path [K, H+1, 4]`` ->
        ``[N, K, hidden]``.

        The ego's path seen from each vehicle is built as ``[H+1, 4, N, K]`` (candidates
        innermost, so every elementwise op sweeps long rows; the candidate-major ``[K, N, H+1,
        4]`` form interleaves four components and cost more than its matrix product)
        and enters the first layer as the transposed operand of one product, which
        reads it in place; every later layer works on ``[N K, width]`` rows in vehicle-major
        order, which the interaction max and the time-major integration read without a
        transpose. The operations per element are those of the candidate-major form, in the
        same order, so the numbers are the same (tests compare them bit for bit).
        """
        n, k, steps = cv.shape[0], ego_path.shape[0], ego_path.shape[1]
        path = ego_path.permute(1, 2, 0)  # [H+1, 4, K], a view
        rel = ego_path.new_empty(steps, 4, n, k)
        torch.sub(path[:, :2, None], cv.permute(1, 2, 0)[:, :2, :, None], out=rel[:, :2])
        rel[:, :2] /= POSITION_SCALE
        rel[:, 2].copy_((path[:, PSI] / HEADING_SCALE)[:, None])
        rel[:, 3].copy_((path[:, V] / SPEED_SCALE)[:, None])
        # [N K, 4 (H+1)] with its columns in the (step, component) order of from_ego's inputs
        hidden = torch.mm(rel.view(steps * 4, n * k).T, self.from_ego.weight.T)
        hidden.view(n, k, -1).add_(encoding.context[0][:, None])
        hidden = self.layer2(hidden.relu_()).relu_()  # [N K, hidden]
        width = hidden.shape[1]
        by_vehicle = hidden.view(n, k, width)
        interaction = pair_interaction(encoding, self.pair_from_vehicle(by_vehicle)
                                       .transpose(0, 1))  # [K, N, I] view of [N, K, I]
        joined = torch.cat([by_vehicle, interaction.transpose(0, 1)], -1)  # [N, K, hidden + I]
        return self.head[0](joined)

    def output_layer(self) -> tuple[torch.Tensor, torch.Tensor]:
        """``(weight [O, hidden], bias [O])`` of everything read from the head's hidden layer:
        the 3 H outputs of the one future, or for a two-mode student those of the future
        under a yield, then under no yield, then the yield logit (O = 6 H + 1)."""
        last = self.head[2]
        if self.config.modes == 1:
            return last.weight, last.bias
        outputs = 3 * self.config.horizon
        head = self.mode_head
        return (torch.cat([head.weight[:outputs], last.weight, head.weight[outputs:]]),
                torch.cat([head.bias[:outputs], last.bias, head.bias[outputs:]]))

    def decode_modes(self, encoding: StudentEncoding, ego_now: torch.Tensor,
                     ego_future: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """A two-mode student's ``(yield_probability [K, N], futures [K, 2 N, H, 4])``,
        mode-major along the vehicle axis (rows 0 .. N-1 under a yield, N .. 2N-1 under no
        yield), for ``ego_now [B, 4]``, ``ego_future [K, H, 4]``."""
        if self.config.modes != 2:
            raise ValueError("this student predicts one future (StudentConfig.modes = 1)")
        if _by_vehicle(encoding, ego_future):
            out = self._outputs_by_vehicle(encoding, ego_now, ego_future)  # [6H+1, N, K]
        else:
            pre = self.head_input(encoding, ego_now, ego_future)  # [K, N, hidden]
            weight, bias = self.output_layer()
            out = torch.nn.functional.linear(pre.relu(), weight, bias).permute(2, 1, 0)
        return self._modes_from_outputs(encoding, out, ego_future.shape[1])

    def _modes_from_outputs(self, encoding: StudentEncoding, out: torch.Tensor,
                            horizon: int) -> tuple[torch.Tensor, torch.Tensor]:
        """``out [6 H + 1, N, K]`` (output rows in :meth:`output_layer` order) -> the two
        modes' integrated futures and the yield probability."""
        n, k = out.shape[1], out.shape[2]
        per_mode = out[:6 * horizon].reshape(2, horizon, 3, n, k)
        steps = per_mode.permute(4, 0, 3, 1, 2).reshape(k, 2 * n, horizon, 3)
        futures = integrate_sequence(encoding.now.repeat(1, 2, 1), steps, encoding.dt)
        return torch.sigmoid(out[6 * horizon]).T, futures

    def decode(self, encoding: StudentEncoding, ego_now: torch.Tensor,
               ego_future: torch.Tensor) -> torch.Tensor:
        """``ego_now [B, 4]`` and ``ego_future [K, H, 4]`` (B = K, or B = 1 shared by all K)
        -> vehicle futures ``[K, N, H, 4]`` (the zero-noise future of a stochastic student;
        the two modes' expectation for a two-mode student)."""
        if self.config.modes == 2:
            probability, futures = self.decode_modes(encoding, ego_now, ego_future)
            return ModePrediction(probability, futures).expectation()
        if _by_vehicle(encoding, ego_future):
            return self._decode_by_vehicle(encoding, ego_now, ego_future)
        pre = self.head_input(encoding, ego_now, ego_future)
        k, n, horizon = pre.shape[0], pre.shape[1], ego_future.shape[1]
        out = self.head[2](pre.relu_()).reshape(k, n, horizon, 3)  # Linear, ReLU, Linear
        return integrate_sequence(encoding.now, out, encoding.dt)

    def _decode_by_vehicle(self, encoding: StudentEncoding, ego_now: torch.Tensor,
                           ego_future: torch.Tensor) -> torch.Tensor:
        """:meth:`decode` of planning's batch: the candidates (on a CPU) in chunks of about
        ``DECODE_CHUNK_ROWS`` (candidate, vehicle) rows, each through the vehicle-major head
        input, the last layer with the weights on the left so that its outputs land in the
        time-major ``[H, 3, N, K]`` layout the integration sweeps (the same numbers as the
        row-wise product), and one integration for all K. Every candidate's prediction
        depends on its own future only, so the chunks change no number (tests)."""
        k, horizon = ego_future.shape[0], ego_future.shape[1]
        n = encoding.now.shape[1]
        out = self._outputs_by_vehicle(encoding, ego_now, ego_future)
        out = out.view(horizon, 3, n, k).permute(3, 2, 0, 1)  # [K, N, H, 3], a view
        return integrate_sequence(encoding.now, out, encoding.dt)

    def _outputs_by_vehicle(self, encoding: StudentEncoding, ego_now: torch.Tensor,
                            ego_future: torch.Tensor) -> torch.Tensor:
        """The output layer's values ``[O, N, K]`` (:meth:`output_layer`) of planning's batch,
        the candidates in chunks through the vehicle-major head input."""
        k = ego_future.shape[0]
        n = encoding.now.shape[1]
        weight, bias = self.output_layer()
        cv, ego_path = self._paths(encoding, ego_now, ego_future)
        out = ego_future.new_empty(weight.shape[0], n, k)
        # (On a GPU one batch: the chunks are for a CPU core's cache, and each costs launches.)
        chunks = -(-k * n // DECODE_CHUNK_ROWS) if ego_future.device.type == "cpu" else 1
        bounds = [round(i * k / chunks) for i in range(chunks + 1)]
        for first, end in zip(bounds[:-1], bounds[1:], strict=True):
            pre = self._head_input_by_vehicle(encoding, cv[0], ego_path[first:end])
            rows = pre.relu_().view(n * (end - first), -1)  # [N kc, hidden]
            out[:, :, first:end] = torch.addmm(bias[:, None], weight,
                                               rows.T).view(-1, n, end - first)
        return out

    def noisy_hidden(self, pre: torch.Tensor, noise: torch.Tensor) -> torch.Tensor:
        """The head's hidden layer under noise: ``relu(pre + g(pre) * W_z z)`` for a
        pre-activation ``pre [..., hidden]`` (:meth:`head_input`, in any layout) and ``noise
        [S, ..., Z]`` that broadcasts against it after ``W_z`` -> ``[S, ..., hidden]``."""
        if self.config.noise == 0:
            raise ValueError("this student is deterministic (StudentConfig.noise = 0)")
        if noise.shape[-1] != self.config.noise:
            raise ValueError(f"noise must have {self.config.noise} components, got "
                             f"{noise.shape[-1]}")
        gain = torch.nn.functional.softplus(self.noise_gain(pre.relu()))
        hidden = self.noise_in(noise) * gain
        hidden += pre
        return hidden.relu_()

    def scenario_outputs(self, pre: torch.Tensor, noise: torch.Tensor) -> torch.Tensor:
        """Head outputs ``[S, K, N, 3 H]`` of ``pre [K, N, hidden]`` (:meth:`head_input`) under
        ``noise [S, B, N, Z]`` (B = 1: one z per scenario and vehicle for all K candidates;
        B = K: one per candidate too, as in training)."""
        return self.head[2](self.noisy_hidden(pre, noise))

    def decode_scenarios(self, encoding: StudentEncoding, ego_now: torch.Tensor,
                         ego_future: torch.Tensor, noise: torch.Tensor) -> torch.Tensor:
        """S futures per candidate and vehicle: ``noise [S, N, Z]`` (shared by all K) ->
        ``[K, S * N, H, 4]``, scenario-major along the vehicle axis (row ``s * N + i`` is
        vehicle i in scenario s), in the layout J reads (``integrate_sequence``).

        The same numbers as :meth:`scenario_outputs` up to float rounding, computed
        candidate-innermost: the head's last layer writes its outputs as ``[H, 3, S N, K]``
        (one matrix product with the weights on the left), which is the time-major layout
        ``integrate_sequence`` sweeps; in the candidate-major layout of the deterministic
        path the S-fold arrays outgrow the cache: at S = 4 its integration took 9x the
        deterministic one, in this layout 3x."""
        pre = self.head_input(encoding, ego_now, ego_future).transpose(0, 1).contiguous()
        n, k, width = pre.shape  # [N, K, hidden]
        horizon = ego_future.shape[1]
        s = noise.shape[0]
        hidden = self.noisy_hidden(pre, noise[:, :, None])  # [S, N, K, hidden]
        last = self.head[2]
        out = torch.addmm(last.bias[:, None], last.weight, hidden.view(-1, width).T)
        out = out.view(horizon, 3, s * n, k).permute(3, 2, 0, 1)  # [K, S*N, H, 3], a view
        return integrate_sequence(encoding.now.repeat(1, s, 1), out, encoding.dt)


def _by_vehicle(encoding: StudentEncoding, ego_future: torch.Tensor) -> bool:
    """Whether :meth:`StudentNet.head_input` takes its vehicle-major form for these inputs."""
    return (encoding.context.shape[0] == 1 and not torch.is_grad_enabled()
            and ego_future.shape[0] * encoding.now.shape[1] >= VEHICLE_MAJOR_MIN_ROWS)


def stochastic_student(base: StudentNet, noise: int = 8) -> StudentNet:
    """A stochastic student with ``base``'s deterministic weights (copied) and a fresh noise
    pathway of size ``noise`` (to be trained by ``training.train_student_noise``)."""
    if noise <= 0:
        raise ValueError(f"noise must be > 0, got {noise}")
    net = StudentNet(StudentConfig(**{**base.config.as_dict(), "noise": noise}))
    state = {k: v for k, v in base.state_dict().items()
             if not k.startswith(("noise_in.", "noise_gain."))}
    missing = net.load_state_dict(state, strict=False).missing_keys
    if sorted(missing) != ["noise_gain.bias", "noise_gain.weight", "noise_in.weight"]:
        raise ValueError(f"base student does not fit: missing {missing}")
    return net


def two_mode_student(base: StudentNet) -> StudentNet:
    """A two-mode student with ``base``'s weights (copied; ``base`` a deterministic one-mode
    student): its no-yield future starts as ``base``'s future, the yield future as a copy of
    it, the yield logit at 0 (probability 1/2), to be fine-tuned on yield labels
    (``training.train_two_mode_student``)."""
    if base.config.modes != 1 or base.config.noise != 0:
        raise ValueError("the base of a two-mode student must be a deterministic one-mode "
                         "student")
    net = StudentNet(StudentConfig(**{**base.config.as_dict(), "modes": 2}))
    missing = net.load_state_dict(base.state_dict(), strict=False).missing_keys
    if sorted(missing) != ["mode_head.bias", "mode_head.weight"]:
        raise ValueError(f"base student does not fit: missing {missing}")
    outputs = 3 * base.config.horizon
    with torch.no_grad():
        net.mode_head.weight[:outputs] = base.head[2].weight
        net.mode_head.bias[:outputs] = base.head[2].bias
        net.mode_head.weight[outputs:] = 0.0
        net.mode_head.bias[outputs:] = 0.0
    return net


def pair_interaction(encoding: StudentEncoding, from_vehicle: torch.Tensor) -> torch.Tensor:
    """``max_j relu(pair[i, j] + from_vehicle[j])`` over the valid ``j != i`` (0 when there is
    none): ``[K, N, I]`` from ``encoding.pair [B, N, N, I]`` and ``from_vehicle [K, N, I]``.

    Computed as ``relu(max_j (pair[i, j] + from_vehicle[j]))`` with the invalid pairs at -inf:
    max and relu commute and both are exact, so these are the numbers of rectifying and
    masking every pair first. Without autograd and with one encoding for all K, the max is a
    running one over j, so the ``[K, N, N, I]`` array (4.8 MB at K = 1500, N = 5, more than
    a core's L2) never exists.
    """
    pair = encoding.pair.masked_fill(~encoding.pair_valid[..., None], float("-inf"))
    if torch.is_grad_enabled() or pair.shape[0] != 1:
        # training (the gradient of amax), or one encoding per candidate: the broadcast form
        return (pair + from_vehicle[:, None, :, :]).amax(2).clamp_min(0.0)
    # One encoding for all K: vehicle-major [i, K, I] arrays, each pair row broadcast over
    # the candidates (an outer broadcast, much cheaper than one over the middle axis).
    pair = pair[0]  # [i, j, I]
    by_vehicle = from_vehicle.transpose(0, 1)  # [j, K, I], a view
    best = pair[:, 0, None] + by_vehicle[0]
    for j in range(1, pair.shape[1]):
        torch.maximum(best, pair[:, j, None] + by_vehicle[j], out=best)
    return best.clamp_min_(0.0).transpose(0, 1)  # [K, N, I], a view


def integrate_sequence(now: torch.Tensor, outputs: torch.Tensor, dt: float) -> torch.Tensor:
    """``now [B, N, 4]`` and ``outputs [K, N, H, 3]`` -> states ``[K, N, H, 4]`` (constant
    acceleration per step; the speed floor at 0 is applied to the cumulated speed).

    Computed time-major, on ``[H, N, K]`` views, and returned as a ``[K, N, H, 4]`` view of
    ``[4, H, N, K]`` memory: the planner's cost reads predictions in that layout
    (``cost.sample_major``), so it gets them without a copy, and the stack of the four
    components is along the outermost axis (a stack along the innermost one interleaves
    them, far slower). Every element is the same number as in the ``[K, N, H]`` form.
    """
    o = outputs.permute(3, 2, 1, 0)  # [3, H, N, K]
    start = now.permute(2, 1, 0)  # [4, N, B]
    v0 = start[V]
    v = (v0 + torch.cumsum(ACCEL_SCALE * o[0] * dt, 0)).clamp(min=0.0)
    psi = start[PSI] + torch.cumsum(YAW_RATE_SCALE * o[1] * dt, 0)
    v_before = torch.cat([v0.expand(-1, v.shape[-1])[None], v[:-1]], 0)
    distance = 0.5 * (v_before + v) * dt
    x = start[X] + torch.cumsum(distance * torch.cos(psi), 0)
    y = start[Y] + torch.cumsum(distance * torch.sin(psi) + LATERAL_SCALE * o[2], 0)
    return torch.stack([x, y, psi, v], 0).permute(3, 2, 1, 0)


class StudentPredictor:
    """Student-SGAN behind the ``Predictor`` interface. The history encoding is cached for
    the context object it was computed from, so the planner's two calls per step (K
    candidates, then the executed plan) encode once; a node can also call :meth:`encode`
    and :meth:`predict_encoded` itself."""

    name = "student"

    def __init__(self, net: StudentNet, history_steps: int = HISTORY_STEPS,
                 sample_period_s: float = SAMPLE_PERIOD_S, name: str = "student") -> None:
        self.name = name
        self._net = ModuleOnDevice(net)
        # The history shape it was trained on (the manifest's ``inputs``) and the one horizon
        # the network predicts: the planner checks both. z per (scenario, vehicle): 0 for a
        # deterministic student, which then offers no predict_scenarios.
        self.capabilities = PredictorCapabilities(
            interactive=True, prediction_horizon=net.config.horizon, history_steps=history_steps,
            sample_period_s=sample_period_s, noise_size=net.config.noise, encodes=True,
            modes=net.config.modes == 2)
        self._cached: tuple[PredictionContext, torch.device, StudentEncoding,
                            torch.Tensor] | None = None

    @property
    def net(self) -> StudentNet:
        return self._net.module  # type: ignore[return-value]

    def encode(self, context: PredictionContext,
               device: torch.device) -> tuple[StudentEncoding, torch.Tensor]:
        """``(encoding, ego_now [1, 4])`` of a context, computed once per context object."""
        cached = self._cached
        if cached is not None and cached[0] is context and cached[1] == device:
            return cached[2], cached[3]
        net = self._net.on(device)
        agents, lane_y, lane_width = context_tensors(context, device, torch.float32)
        mask = torch.ones(1, agents.shape[1], dtype=torch.bool, device=device)
        with torch.inference_mode():
            encoding = net.encode(agents, mask, lane_y, lane_width, context.dt)
        ego_now = agents[:, 0, -1]
        self._cached = (context, device, encoding, ego_now)
        return encoding, ego_now

    def predict_encoded(self, encoding: StudentEncoding, ego_now: torch.Tensor,
                        ego_futures: torch.Tensor) -> torch.Tensor:
        with torch.inference_mode():
            return self.net.decode(encoding, ego_now, ego_futures)

    def predict(self, context: PredictionContext, ego_futures: torch.Tensor) -> torch.Tensor:
        if context.num_vehicles == 0:
            return ego_futures.new_zeros(ego_futures.shape[0], 0, ego_futures.shape[1], 4)
        encoding, ego_now = self.encode(context, ego_futures.device)
        return self.predict_encoded(encoding, ego_now, ego_futures.to(torch.float32))

    def predict_modes(self, context: PredictionContext,
                      ego_futures: torch.Tensor) -> ModePrediction:
        """A two-mode student's yield probability and futures under yield / no yield
        (``StudentNet.decode_modes``)."""
        k, horizon = ego_futures.shape[0], ego_futures.shape[1]
        if context.num_vehicles == 0:
            return ModePrediction(ego_futures.new_zeros(k, 0),
                                  ego_futures.new_zeros(k, 0, horizon, 4))
        encoding, ego_now = self.encode(context, ego_futures.device)
        with torch.inference_mode():
            probability, futures = self.net.decode_modes(encoding, ego_now,
                                                         ego_futures.to(torch.float32))
        return ModePrediction(probability, futures)

    def predict_scenarios(self, context: PredictionContext, ego_futures: torch.Tensor,
                          noise: torch.Tensor) -> torch.Tensor:
        """``noise [S, N, Z]`` -> ``[K, S * N, H, 4]`` (see ``StudentNet.decode_scenarios``).
        One z per scenario and vehicle for all K candidates."""
        k, horizon = ego_futures.shape[0], ego_futures.shape[1]
        if context.num_vehicles == 0:
            return ego_futures.new_zeros(k, 0, horizon, 4)
        if noise.dim() != 3 or noise.shape[1] != context.num_vehicles:
            raise ValueError(f"noise must be [S, N={context.num_vehicles}, Z], got "
                             f"{tuple(noise.shape)}")
        encoding, ego_now = self.encode(context, ego_futures.device)
        with torch.inference_mode():
            return self.net.decode_scenarios(encoding, ego_now, ego_futures.to(torch.float32),
                                             noise.to(ego_futures.device, torch.float32))
