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

So the interaction with the ego's future is learned by a feed-forward map, not obtained by
rolling a one-step model: this is not the teacher with fewer steps. Training
(``training.py``) regresses the teacher's z = 0 rollouts on real histories with sampled ego
candidates, plus the recorded futures.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import torch
from torch import nn

from iann_mppi_ros.core.bicycle_model import PSI, V, X, Y
from iann_mppi_ros.core.predictor import PredictionContext, constant_velocity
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


@dataclass(frozen=True)
class StudentConfig:
    horizon: int = 8
    embed: int = 16
    encoder_hidden: int = 32
    pool_hidden: int = 32
    pool_out: int = 32
    hidden: int = 64
    interaction: int = 32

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

    def decode(self, encoding: StudentEncoding, ego_now: torch.Tensor,
               ego_future: torch.Tensor) -> torch.Tensor:
        """``ego_now [B, 4]`` and ``ego_future [K, H, 4]`` (B = K, or B = 1 shared by all K)
        -> vehicle futures ``[K, N, H, 4]``."""
        cfg = self.config
        now, dt = encoding.now, encoding.dt
        horizon = ego_future.shape[1]
        if horizon != cfg.horizon:
            raise ValueError(f"the student predicts {cfg.horizon} steps, got a {horizon}-step "
                             "ego future")
        cv = constant_velocity(now, horizon, dt)  # [B, N, H, 4]
        cv = torch.cat([now[:, :, None], cv], 2)
        ego_path = torch.cat([ego_now.expand(ego_future.shape[0], 4)[:, None], ego_future], 1)
        ego_rel = torch.cat([
            (ego_path[:, None, :, :2] - cv[..., :2]) / POSITION_SCALE,
            (ego_path[:, None, :, PSI, None] / HEADING_SCALE).expand(-1, now.shape[1], -1, -1),
            (ego_path[:, None, :, V, None] / SPEED_SCALE).expand(-1, now.shape[1], -1, -1),
        ], -1)  # [K, N, H+1, 4]
        k, n = ego_rel.shape[0], ego_rel.shape[1]
        hidden = torch.relu(encoding.context + self.from_ego(ego_rel.reshape(k, n, -1)))
        hidden = torch.relu(self.layer2(hidden))  # [K, N, hidden]
        # Vehicle-to-vehicle: pair [B, i, j, I] + what vehicle j does in this candidate.
        pair = torch.relu(encoding.pair + self.pair_from_vehicle(hidden)[:, None, :, :])
        pair = pair.masked_fill(~encoding.pair_valid[..., None], 0.0)
        interaction = pair.amax(2)  # ReLU outputs >= 0, so masked pairs (0) never win wrongly
        out = self.head(torch.cat([hidden, interaction], -1)).reshape(k, n, horizon, 3)
        return integrate_sequence(now, out, dt)


def integrate_sequence(now: torch.Tensor, outputs: torch.Tensor, dt: float) -> torch.Tensor:
    """``now [B, N, 4]`` and ``outputs [K, N, H, 3]`` -> states ``[K, N, H, 4]`` (constant
    acceleration per step; the speed floor at 0 is applied to the cumulated speed)."""
    v0 = now[..., V, None]
    v = (v0 + torch.cumsum(ACCEL_SCALE * outputs[..., 0] * dt, -1)).clamp(min=0.0)
    psi = now[..., PSI, None] + torch.cumsum(YAW_RATE_SCALE * outputs[..., 1] * dt, -1)
    v_before = torch.cat([v0.expand(v.shape[0], -1, 1), v[..., :-1]], -1)
    distance = 0.5 * (v_before + v) * dt
    x = now[..., X, None] + torch.cumsum(distance * torch.cos(psi), -1)
    y = now[..., Y, None] + torch.cumsum(distance * torch.sin(psi)
                                         + LATERAL_SCALE * outputs[..., 2], -1)
    return torch.stack([x, y, psi, v], -1)


class StudentPredictor:
    """Student-SGAN behind the ``Predictor`` interface. The history encoding is cached for
    the context object it was computed from, so the planner's two calls per step (K
    candidates, then the executed plan) encode once; a node can also call :meth:`encode`
    and :meth:`predict_encoded` itself."""

    name = "student"
    interactive = True

    def __init__(self, net: StudentNet, history_steps: int = HISTORY_STEPS,
                 sample_period_s: float = SAMPLE_PERIOD_S) -> None:
        self._net = ModuleOnDevice(net)
        # The history shape it was trained on (the manifest's ``inputs``): the planner checks.
        self.history_steps = history_steps
        self.sample_period_s = sample_period_s
        self._cached: tuple[PredictionContext, torch.device, StudentEncoding,
                            torch.Tensor] | None = None

    @property
    def prediction_horizon(self) -> int:
        """The one horizon this network predicts (planners check it at construction)."""
        return self.net.config.horizon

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
