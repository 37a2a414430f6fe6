"""A minimal PyTorch policy-gradient loop on pedigree's vector env, end to
end: a few iterations of REINFORCE with a learned baseline, on a tiny
network. It asserts what so short a run can show: the loop runs, losses
stay finite, and the update moves the policy."""

import numpy as np
import pytest

import pedigree

torch = pytest.importorskip("torch")

FAST = """
[task]
episode_s = 1.0
"""


def test_a_reinforce_loop_runs_a_few_iterations():
    torch.manual_seed(0)
    env = pedigree.make_vec_env(FAST, num_envs=8, terrains=["flat:0.0"], seed=3)
    d = env.single_observation_space.shape[0]
    a = env.single_action_space.shape[0]
    actor = torch.nn.Sequential(torch.nn.Linear(d, 16), torch.nn.ELU(), torch.nn.Linear(16, a))
    critic = torch.nn.Sequential(torch.nn.Linear(d, 16), torch.nn.ELU(), torch.nn.Linear(16, 1))
    log_std = torch.nn.Parameter(torch.full((a,), -0.7))
    params = [*actor.parameters(), *critic.parameters(), log_std]
    opt = torch.optim.Adam(params, lr=3e-3)
    before = torch.cat([p.detach().flatten().clone() for p in params])
    obs, _ = env.reset(seed=3)
    gamma, horizon = 0.99, 16
    for _ in range(4):
        logps, values, rewards, dones = [], [], [], []
        for _ in range(horizon):
            x = torch.from_numpy(obs)
            dist = torch.distributions.Normal(actor(x), log_std.exp())
            action = dist.sample()
            logps.append(dist.log_prob(action).sum(-1))
            values.append(critic(x).squeeze(-1))
            obs, reward, terminated, truncated, _ = env.step(action.numpy())
            rewards.append(torch.from_numpy(reward))
            dones.append(torch.from_numpy(terminated | truncated).float())
        with torch.no_grad():
            ret = critic(torch.from_numpy(obs)).squeeze(-1)
        returns = []
        for r, done in zip(reversed(rewards), reversed(dones)):
            ret = r + gamma * ret * (1.0 - done)
            returns.append(ret)
        returns = torch.stack(returns[::-1])
        values = torch.stack(values)
        advantage = (returns - values).detach()
        loss = -(torch.stack(logps) * advantage).mean() + 0.5 * (returns - values).pow(2).mean()
        assert torch.isfinite(loss)
        opt.zero_grad()
        loss.backward()
        opt.step()
    after = torch.cat([p.detach().flatten() for p in params])
    assert not torch.equal(before, after)
    assert np.isfinite(obs).all()
