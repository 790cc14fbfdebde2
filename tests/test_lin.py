"""Lin et al.'s agents: the quantile Huber loss, the IQN / DQN targets, the encoders, the recipes."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
import torch
from test_offpolicy import Chain  # tests/ is on sys.path (pytest prepend import mode)

from marineformer.algos.offpolicy import OffPolicyConfig
from marineformer.algos.value import ValueLearner, quantile_huber
from marineformer.config import EnvConfig
from marineformer.errors import ConfigError
from marineformer.nn.lin import ACTION_TABLE, RISK_MIN, action_index
from marineformer.nn.marineformer import NetworkConfig, build_actor_critic
from marineformer.policies.catalog import method_of
from marineformer.recipes import load_recipe
from marineformer.spaces import obs_shapes

MLP = NetworkConfig(arch="mlp", mlp_hidden=(32, 32), norm_obs=False, head_hidden=32)


def test_quantile_huber_by_hand() -> None:
    # z = (0, 1) at τ = (¼, ¾) against the samples (½, 3), κ = 1:
    # k=0: δ = ½ → ½·¼ · ¼ = 1/32, δ = 3 → (3 - ½) · ¼ = 5/8; mean 21/64
    # k=1: δ = -½ → ⅛ · |¾ - 1| = 1/32, δ = 2 → (2 - ½) · ¾ = 9/8; mean 37/64; sum 58/64
    z = torch.tensor([[0.0, 1.0]])
    loss = quantile_huber(z, torch.tensor([[0.5, 3.0]]), torch.tensor([[0.25, 0.75]]), 1.0)
    assert float(loss) == pytest.approx(58 / 64)


def test_quantile_huber_fits_the_quantiles_of_a_distribution() -> None:
    torch.manual_seed(0)
    taus = torch.tensor([[0.1, 0.5, 0.9]])
    z = torch.zeros(1, 3, requires_grad=True)
    opt = torch.optim.Adam([z], lr=0.02)
    for _ in range(1500):
        samples = torch.rand(1, 256) * 4.0  # U(0, 4): quantiles 0.4, 2, 3.6
        loss = quantile_huber(z, samples, taus, kappa=0.05)
        opt.zero_grad()
        loss.backward()
        opt.step()
    assert z.detach()[0].tolist() == pytest.approx([0.4, 2.0, 3.6], abs=0.15)


def test_action_table_round_trips_through_its_index() -> None:
    assert action_index(ACTION_TABLE).tolist() == list(range(9))
    assert sorted({tuple(a) for a in ACTION_TABLE.tolist()}) == [
        (x, y) for x in (-1.0, 0.0, 1.0) for y in (-1.0, 0.0, 1.0)
    ]


# ----------------------------------------------------------------------------- toy envs
class Pick(gym.Env):
    """One step: the observation is one of the 9 table points (scaled by 0.5), the reward
    -|a - 2·x|²; the best discrete action is the table point itself."""

    observation_space = gym.spaces.Box(-1.0, 1.0, (2,), np.float32)
    action_space = gym.spaces.Box(-1.0, 1.0, (2,), np.float32)

    def reset(self, *, seed=None, options=None):  # noqa: ANN001, ANN201
        super().reset(seed=seed)
        self.x = ACTION_TABLE[int(self.np_random.integers(9))].numpy() * 0.5
        return self.x.astype(np.float32), {}

    def step(self, action):  # noqa: ANN001, ANN201
        r = -float(np.square(np.asarray(action) - 2 * self.x).sum())
        return self.x.astype(np.float32), r, True, False, {}


def _vec(make, n: int = 4) -> gym.vector.VectorEnv:  # noqa: ANN001
    return gym.vector.SyncVectorEnv(
        [make for _ in range(n)], autoreset_mode=gym.vector.AutoresetMode.SAME_STEP
    )


def _value_cfg(algo: str, **kw: float) -> OffPolicyConfig:
    base = dict(
        algo=algo,
        batch=64,
        segment=1,
        learning_starts=128,
        rollout_steps=1,
        updates_per_rollout=2,
        reward_scale=1.0,
        critic_lr=3e-3,
        tau=0.05,
        epsilon_steps=500,
        n_quantiles=16,
    )
    return OffPolicyConfig(**{**base, **kw})  # type: ignore[arg-type]


@pytest.mark.parametrize(  # iqn: slow since issue 54 (6 s each; the targets are the learner's, dqn stays)
    "algo", ["dqn", pytest.param("iqn", marks=pytest.mark.slow)]
)
@pytest.mark.parametrize("terminate, expected", [(True, 1.0), (False, 2.0)])
def test_value_targets_bootstrap_through_truncation_only(algo: str, terminate: bool, expected: float) -> None:
    agent = ValueLearner(
        _vec(lambda: Chain(terminate, action_dim=2)), _value_cfg(algo, gamma=0.5, segment=4), MLP, seed=0
    )
    agent.learn(1500)
    with torch.no_grad():
        feat = agent.actor.backbone.sequence(torch.tensor([[[0.75]]]), torch.ones(1, 1, dtype=torch.bool))[0]
        q = agent.head.q_values(feat)[0]  # every action is worth the same here
    assert q.tolist() == pytest.approx([expected] * 9, abs=0.3)


@pytest.mark.parametrize("algo", ["dqn", "iqn"])
def test_each_value_agent_learns_a_small_task(algo: str) -> None:
    agent = ValueLearner(_vec(Pick, 8), _value_cfg(algo, gamma=0.9), MLP, seed=0)
    agent.learn(4000)
    xs = ACTION_TABLE * 0.5
    with torch.no_grad():
        feat = agent.actor.backbone.sequence(xs[:, None, :], torch.ones(9, 1, dtype=torch.bool))[:, 0]
        a = agent.deterministic(feat)
    assert a.tolist() == ACTION_TABLE.tolist()


def test_value_agents_refuse_demonstrations() -> None:
    with pytest.raises(ConfigError, match="demo_episodes"):
        ValueLearner(_vec(Pick), _value_cfg("dqn", demo_episodes=5), MLP)


# ----------------------------------------------------------------------------- the marine network
def _obs(cfg: EnvConfig, rng: np.random.Generator) -> dict[str, torch.Tensor]:
    obs = {
        k: torch.from_numpy(rng.normal(size=(3, *s)).astype(np.float32)) for k, s in obs_shapes(cfg).items()
    }
    obs["so"][..., 0] = cfg.sensors.sonar_range
    obs["so"][..., 1] = 0.0
    obs["ao_mask"][:] = 0.0
    return obs


def test_lin_encoder_risk_level_and_flow_input() -> None:
    cfg = EnvConfig()
    rng = np.random.default_rng(0)
    obs = _obs(cfg, rng)
    rng_ = cfg.sensors.sonar_range
    obs["so"][1, 3] = torch.tensor([0.5 * rng_, 1.0])  # a sonar return at half range
    obs["ao_mask"][2, 0] = 1.0  # a tracked obstacle 0.2 range away (centre minus radius)
    obs["ao"][2, 0, :2] = torch.tensor([0.3 * rng_, 0.0])
    obs["ao"][2, 0, -1] = 0.1 * rng_
    obs["ao"][2, 1:] = 0.0
    for no_flow in (True, False):
        net = build_actor_critic(NetworkConfig(arch="lin", no_flow=no_flow), cfg, seed=0)
        feat = net.backbone.encoder(obs)
        assert feat[:, -1].tolist() == pytest.approx([1.0, 0.5, 0.2])
        other = {**obs, "cf": obs["cf"] + 1.0}
        changed = not torch.allclose(net.backbone.encoder(other), feat)
        assert changed is not no_flow  # "+ velocity" reads the flow grid, the plain agent does not
    obs["so"][0, 0] = torch.tensor([0.0, 1.0])
    assert float(net.backbone.encoder(obs)[0, -1].detach()) == pytest.approx(RISK_MIN)


def test_q_head_policy_loads_and_acts_on_the_table() -> None:
    from marineformer.policies.checkpoints import MarineBatchPolicy

    cfg = EnvConfig()
    net = build_actor_critic(NetworkConfig(arch="lin", q_head="iqn"), cfg, seed=0)
    pol = MarineBatchPolicy(net, cfg, 3)
    obs = {k: v.numpy() for k, v in _obs(cfg, np.random.default_rng(1)).items()}
    act = np.asarray(pol.act(obs))
    w = cfg.world
    table = {(float(dv) * w.max_delta_v, float(dt) * w.max_delta_theta) for dv, dt in ACTION_TABLE.tolist()}
    for a in act:
        assert min(abs(a[0] - x) + abs(a[1] - y) for x, y in table) < 1e-6


def test_method_names_and_recipe_bases(tmp_path) -> None:  # noqa: ANN001
    assert method_of("iqn", "lin") == "m-a-iqn-vel"
    assert method_of("aciqn", "lin", no_flow=True) == "m-ac-iqn"
    assert method_of("sac", "marineformer") == "mf-sac"
    with pytest.raises(ConfigError, match="lin"):
        method_of("td3", "lin")
    r = load_recipe("configs/lin/m-a-iqn-vel.toml")
    assert (r["run"]["algo"], r["network"]["no_flow"], r["network"]["arch"]) == ("iqn", False, "lin")
    (tmp_path / "a.toml").write_text('base = "b.toml"\n[run]\nseed = 1\n')
    (tmp_path / "b.toml").write_text('base = "a.toml"\n')
    with pytest.raises(ConfigError, match="back to itself"):
        load_recipe(tmp_path / "a.toml")
