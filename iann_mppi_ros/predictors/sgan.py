"""SGAN teacher (Social GAN, Gupta et al. 2018) as the paper's one-step model phi.

Generator (phi, paper eq. nn-prediction): every agent (the ego first, then the N vehicles) has
an LSTM encoder over its per-step motion (``features.motion_features``: displacements, heading,
speed, lateral offset); a pooling module gives each vehicle a summary of all other agents, ego
included (SGAN's pool net: an MLP on each other agent's relative position and velocity and its
encoder state, max-pooled over agents); a noise vector z joins them; an LSTM decoder, its state
initialised from ``[h_i, P_i, z_i]``, takes one step from the vehicle's last motion and outputs
the vehicle's acceleration, yaw rate and a lateral correction, integrated kinematically into
its next state. Discriminator: an LSTM over a vehicle's observed + predicted motion together
with the ego's relative position and velocity at each step, scoring real vs generated.

Rollout (paper eq. interactive_prediction): after each step the ego's candidate state and the
predicted vehicle states are appended to the history. The LSTM encoders make the append cheap:
each agent's encoder takes one more step, which is exactly encoding the grown history. The
history part is encoded once per planning step and shared by all K candidates; the rollout then
runs all K x N vehicles together. The noise z is held fixed over a rollout (one coherent
"intention" per sample); the planner uses z = 0.

Training (``training.py``): adversarial loss plus SGAN's best-of-k variety loss over closed-loop
rollouts that feed the ego's recorded future, and, because the planner consumes the single
z = 0 prediction, an L2 term on that sample too.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import torch
from torch import nn

from iann_mppi_ros.core.array_namespace import to_device
from iann_mppi_ros.core.bicycle_model import PSI, V, X, Y
from iann_mppi_ros.core.predictor import PredictionContext, PredictorCapabilities
from iann_mppi_ros.predictors.features import (
    HISTORY_STEPS,
    MOTION_FEATURES,
    SAMPLE_PERIOD_S,
    motion_features,
    relative_kinematics,
)

ACCEL_SCALE = 2.0  # [m/s^2] per unit of network output
YAW_RATE_SCALE = 0.1  # [rad/s]
LATERAL_SCALE = 0.1  # [m] per step
AGENT_FEATURES = MOTION_FEATURES + 1  # + "is the ego" flag


@dataclass(frozen=True)
class SganConfig:
    embed: int = 16
    encoder_hidden: int = 32
    pool_hidden: int = 64
    pool_out: int = 32
    noise: int = 8
    decoder_hidden: int = 32
    discriminator_hidden: int = 32

    def as_dict(self) -> dict[str, int]:
        return asdict(self)


def integrate(states: torch.Tensor, outputs: torch.Tensor, dt: float) -> torch.Tensor:
    """Next states from ``states [..., 4]`` and network ``outputs [..., 3]`` (acceleration,
    yaw rate, lateral correction; scaled): constant acceleration over ``dt``, speed >= 0."""
    v = states[..., V]
    v_next = (v + ACCEL_SCALE * outputs[..., 0] * dt).clamp(min=0.0)
    psi_next = states[..., PSI] + YAW_RATE_SCALE * outputs[..., 1] * dt
    distance = 0.5 * (v + v_next) * dt
    x = states[..., X] + distance * torch.cos(psi_next)
    y = states[..., Y] + distance * torch.sin(psi_next) + LATERAL_SCALE * outputs[..., 2]
    return torch.stack([x, y, psi_next, v_next], -1)


class AgentEncoder(nn.Module):
    """Per-agent LSTM over motion features; one ``step`` per appended state."""

    def __init__(self, embed: int, hidden: int) -> None:
        super().__init__()
        self.embed = nn.Linear(AGENT_FEATURES, embed)
        self.cell = nn.LSTMCell(embed, hidden)
        self.hidden = hidden

    def step(self, features: torch.Tensor,
             state: tuple[torch.Tensor, torch.Tensor] | None) -> tuple[torch.Tensor, torch.Tensor]:
        """``features [..., F]`` -> new ``(h, c)`` of shape ``[..., hidden]``."""
        lead = features.shape[:-1]
        x = torch.relu(self.embed(features)).reshape(-1, self.embed.out_features)
        if state is not None:
            state = (state[0].reshape(-1, self.hidden), state[1].reshape(-1, self.hidden))
        h, c = self.cell(x, state)
        return h.reshape(*lead, self.hidden), c.reshape(*lead, self.hidden)

    def encode(self, features: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """``features [..., T, F]`` -> final ``(h, c)``."""
        state = None
        for t in range(features.shape[-2]):
            state = self.step(features[..., t, :], state)
        assert state is not None
        return state


class SocialPooling(nn.Module):
    """SGAN pool net: for each query vehicle, max over the other agents of an MLP on their
    relative kinematics and encoder state. The first layer is split into a relative part and
    a per-agent part so the encoder states are projected once per agent, not once per pair."""

    def __init__(self, embed: int, hidden_in: int, hidden: int, out: int) -> None:
        super().__init__()
        self.relative = nn.Sequential(nn.Linear(4, embed), nn.ReLU())
        self.from_relative = nn.Linear(embed, hidden)
        self.from_state = nn.Linear(hidden_in, hidden, bias=False)
        self.out = nn.Linear(hidden, out)

    def forward(self, queries: torch.Tensor, agents: torch.Tensor, agent_hidden: torch.Tensor,
                valid: torch.Tensor) -> torch.Tensor:
        """``queries [B, N, 4]`` (vehicle states), ``agents [B, A, 4]``, ``agent_hidden
        [B, A, Hd]``, ``valid [B, N, A]`` (pairs to pool over) -> ``[B, N, out]``."""
        rel = relative_kinematics(queries[:, :, None], agents[:, None])  # [B, N, A, 4]
        pre = self.from_relative(self.relative(rel)) + self.from_state(agent_hidden)[:, None]
        pooled = self.out(torch.relu(pre))
        pooled = pooled.masked_fill(~valid[..., None], -1e4)
        return torch.relu(pooled.amax(2))  # no valid pair -> 0


def agent_features(states: torch.Tensor, lane_y: torch.Tensor,
                   lane_width: torch.Tensor) -> torch.Tensor:
    """``states [B, A, T, 4]`` (agent 0 = ego) -> ``[B, A, T-1, AGENT_FEATURES]``."""
    motion = motion_features(states, lane_y[:, None], lane_width[:, None])
    flag = torch.zeros_like(motion[..., :1])
    flag[:, 0] = 1.0
    return torch.cat([motion, flag], -1)


class SganGenerator(nn.Module):
    """phi: encoders, pooling, noise, one-step LSTM decoder; and its rollout."""

    def __init__(self, config: SganConfig | None = None) -> None:
        super().__init__()
        self.config = config = config or SganConfig()
        self.encoder = AgentEncoder(config.embed, config.encoder_hidden)
        self.pool = SocialPooling(config.embed, config.encoder_hidden, config.pool_hidden,
                                  config.pool_out)
        self.decoder_init = nn.Sequential(
            nn.Linear(config.encoder_hidden + config.pool_out + config.noise,
                      config.decoder_hidden), nn.Tanh())
        self.decoder_embed = nn.Linear(AGENT_FEATURES, config.embed)
        self.decoder = nn.LSTMCell(config.embed, config.decoder_hidden)
        self.head = nn.Linear(config.decoder_hidden, 3)

    def encode_history(self, states: torch.Tensor, lane_y: torch.Tensor,
                       lane_width: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """``states [B, A, T, 4]`` -> encoder ``(h, c)`` ``[B, A, Hd]`` after the history."""
        return self.encoder.encode(agent_features(states, lane_y, lane_width))

    def step(self, encoded: tuple[torch.Tensor, torch.Tensor], now: torch.Tensor,
             last_features: torch.Tensor, valid: torch.Tensor, noise: torch.Tensor,
             dt: float) -> torch.Tensor:
        """phi: next vehicle states ``[B, N, 4]`` from the encoded history, the agents' current
        states ``now [B, A, 4]`` and last motion features ``[B, A, F]``, pooling pairs
        ``valid [B, N, A]`` and ``noise [B, N, Z]``."""
        h = encoded[0]
        vehicles = now[:, 1:]
        pooled = self.pool(vehicles, now, h, valid)
        h0 = self.decoder_init(torch.cat([h[:, 1:], pooled, noise], -1))
        x = torch.relu(self.decoder_embed(last_features[:, 1:]))
        b, n, _ = x.shape
        dec_h, _ = self.decoder(x.reshape(b * n, -1),
                                (h0.reshape(b * n, -1), torch.zeros_like(h0).reshape(b * n, -1)))
        return integrate(vehicles, self.head(dec_h).reshape(b, n, 3), dt)

    def rollout(self, encoded: tuple[torch.Tensor, torch.Tensor], history: torch.Tensor,
                agent_mask: torch.Tensor, ego_future: torch.Tensor, lane_y: torch.Tensor,
                lane_width: torch.Tensor, noise: torch.Tensor, dt: float) -> torch.Tensor:
        """Paper eq. interactive_prediction: ``[B, N, H, 4]`` conditioned on ``ego_future
        [B, H, 4]``. ``history [B, A, T, 4]`` (only its last two rows are used here),
        ``agent_mask [B, A]``; ``encoded`` from :meth:`encode_history` (may be broadcast)."""
        horizon = ego_future.shape[1]
        valid = agent_mask[:, None, :].expand(-1, agent_mask.shape[1] - 1, -1).clone()
        valid[:, :, 1:] &= ~torch.eye(valid.shape[1], dtype=torch.bool, device=valid.device)
        previous, now = history[:, :, -2], history[:, :, -1]
        last = agent_features(torch.stack([previous, now], 2), lane_y, lane_width)[:, :, 0]
        out = []
        for t in range(horizon):
            vehicles = self.step(encoded, now, last, valid, noise, dt)
            out.append(vehicles)
            nxt = torch.cat([ego_future[:, t, None], vehicles], 1)
            # Append the ego candidate and the predictions to the history: one encoder step.
            last = agent_features(torch.stack([now, nxt], 2), lane_y, lane_width)[:, :, 0]
            encoded = self.encoder.step(last, encoded)
            now = nxt
        return torch.stack(out, 2)


class SganDiscriminator(nn.Module):
    """Real vs generated, per vehicle, from its motion over history + future and the ego's
    relative kinematics at each step (so yielding is judged against what the ego did)."""

    def __init__(self, config: SganConfig | None = None) -> None:
        super().__init__()
        config = config or SganConfig()
        self.embed = nn.Linear(MOTION_FEATURES + 4, config.embed)
        self.lstm = nn.LSTM(config.embed, config.discriminator_hidden, batch_first=True)
        self.classify = nn.Sequential(
            nn.Linear(config.discriminator_hidden, config.discriminator_hidden), nn.ReLU(),
            nn.Linear(config.discriminator_hidden, 1))

    def forward(self, vehicle: torch.Tensor, ego: torch.Tensor, lane_y: torch.Tensor,
                lane_width: torch.Tensor) -> torch.Tensor:
        """``vehicle [B, S, 4]``, ``ego [B, S, 4]`` (history + future) -> logits ``[B]``."""
        motion = motion_features(vehicle, lane_y, lane_width)
        rel = relative_kinematics(vehicle[:, 1:], ego[:, 1:])
        x = torch.relu(self.embed(torch.cat([motion, rel], -1)))
        _, (h, _) = self.lstm(x)
        return self.classify(h[-1]).squeeze(-1)


def context_tensors(context: PredictionContext, device: torch.device, dtype: torch.dtype,
                    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """``(agents [1, A, T, 4] (ego first), lane_y [1], lane_width [1])`` of a context."""
    ego = context.ego_history.to(device=device, dtype=dtype)
    vehicles = context.vehicle_history.to(device=device, dtype=dtype)
    agents = torch.cat([ego[None], vehicles], 0)[None]
    road = context.road
    # (to_device: a blocking host-to-GPU copy would wait for the planner's queued kernels)
    lane_y = to_device([road.lane_centers_y[road.target_lane]], dtype, device)
    lane_width = to_device([road.lane_width], dtype, device)
    return agents, lane_y, lane_width


class ModuleOnDevice:
    """Keeps a module on the device of the tensors it is asked about (moved once)."""

    def __init__(self, module: nn.Module) -> None:
        self.module = module.eval()
        self._device = next(module.parameters()).device

    def on(self, device: torch.device) -> nn.Module:
        if device != self._device:
            self.module.to(device)
            self._device = device
        return self.module


class TeacherPredictor:
    """The SGAN teacher rolled out step by step on the K ego candidates (z = 0)."""

    name = "teacher"

    def __init__(self, generator: SganGenerator, history_steps: int = HISTORY_STEPS,
                 sample_period_s: float = SAMPLE_PERIOD_S) -> None:
        self._generator = ModuleOnDevice(generator)
        # The history shape it was trained on (the manifest's ``inputs``): the planner checks;
        # any horizon (a step-by-step rollout); z per (scenario, vehicle) of predict_scenarios.
        self.capabilities = PredictorCapabilities(
            interactive=True, history_steps=history_steps, sample_period_s=sample_period_s,
            noise_size=generator.config.noise)

    @property
    def generator(self) -> SganGenerator:
        return self._generator.module  # type: ignore[return-value]

    def predict(self, context: PredictionContext, ego_futures: torch.Tensor) -> torch.Tensor:
        k = ego_futures.shape[0]
        n = context.num_vehicles
        if n == 0:
            return ego_futures.new_zeros(k, 0, ego_futures.shape[1], 4)
        net = self._generator.on(ego_futures.device)
        agents, lane_y, lane_width = context_tensors(context, ego_futures.device,
                                                     ego_futures.dtype)
        with torch.inference_mode():
            h, c = net.encode_history(agents, lane_y, lane_width)
            encoded = (h.expand(k, -1, -1), c.expand(k, -1, -1))
            mask = torch.ones(k, n + 1, dtype=torch.bool, device=ego_futures.device)
            noise = ego_futures.new_zeros(k, n, net.config.noise)
            return net.rollout(encoded, agents.expand(k, -1, -1, -1), mask, ego_futures,
                               lane_y.expand(k), lane_width.expand(k), noise, context.dt)

    def predict_scenarios(self, context: PredictionContext, ego_futures: torch.Tensor,
                          noise: torch.Tensor) -> torch.Tensor:
        """``noise [S, N, Z]`` (one z per scenario and vehicle, held over the rollout and shared
        by all K candidates) -> ``[K, S * N, H, 4]``, row ``s * N + i`` vehicle i in scenario
        s: K x S rollouts."""
        k, horizon = ego_futures.shape[0], ego_futures.shape[1]
        n = context.num_vehicles
        if n == 0:
            return ego_futures.new_zeros(k, 0, horizon, 4)
        s = noise.shape[0]
        size = self.capabilities.noise_size
        if tuple(noise.shape[1:]) != (n, size):
            raise ValueError(f"noise must be [S, N={n}, Z={size}], got "
                             f"{tuple(noise.shape)}")
        device = ego_futures.device
        net = self._generator.on(device)
        agents, lane_y, lane_width = context_tensors(context, device, ego_futures.dtype)
        b = k * s
        with torch.inference_mode():
            h, c = net.encode_history(agents, lane_y, lane_width)
            encoded = (h.expand(b, -1, -1), c.expand(b, -1, -1))
            mask = torch.ones(b, n + 1, dtype=torch.bool, device=device)
            z = noise.to(device, ego_futures.dtype).repeat_interleave(k, 0)  # [S*K, N, Z]
            out = net.rollout(encoded, agents.expand(b, -1, -1, -1), mask,
                              ego_futures.repeat(s, 1, 1), lane_y.expand(b),
                              lane_width.expand(b), z, context.dt)  # [S*K, N, H, 4]
        return out.reshape(s, k, n, horizon, 4).transpose(0, 1).reshape(k, s * n, horizon, 4)
