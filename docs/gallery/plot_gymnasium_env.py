"""
The learned model as a Gymnasium environment
============================================

Learn Pendulum-v1 from ten random episodes, then wrap the model as a
:class:`gymnasium.Env` (:class:`casml.envs.ModelEnv`): ``reset`` draws one
of the model's start states, ``step`` samples the next state from the
model, and the reward is a function of the transition that we pass in.  It
passes Gymnasium's own :func:`~gymnasium.utils.env_checker.check_env`, so any
agent written for Gymnasium can train on the model instead of the simulator.
"""

import matplotlib.pyplot as plt
import numpy as np
from gymnasium.utils.env_checker import check_env

import casml
from casml.envs import ModelEnv, spaces_from_metadata
from casml.policies import random_policy

with casml.make_backend("gymnasium", id="Pendulum-v1") as pendulum:
    torques = random_policy(pendulum.metadata, 100, np.random.default_rng(0), smoothness=0.5)
    episodes = casml.sample_trajectories(pendulum, torques, 10, seed=0)
    observation_space, action_space = spaces_from_metadata(pendulum.metadata)

model = casml.CASML.paper(
    retrieval={"name": "knn", "k": 10, "state_scale": "standardize"},
    retention={"name": "casml", "tau": 0.05, "sigma": 0.05},
).fit(episodes)


def reward(s, a, s2):
    """Pendulum-v1's reward, on one transition or a batch of them."""
    theta = np.arctan2(s[..., 1], s[..., 0])
    return -(theta**2 + 0.1 * s[..., 2] ** 2 + 0.001 * a[..., 0] ** 2)


env = ModelEnv(model, reward, max_episode_steps=100, action_space=action_space)
check_env(env, skip_render_check=True)

obs, info = env.reset(seed=0)
env.action_space.seed(0)
observations, rewards = [obs], []
while True:
    obs, r, terminated, truncated, info = env.step(env.action_space.sample())
    observations.append(obs)
    rewards.append(r)
    if terminated or truncated:
        break
print(f"{len(rewards)} steps in the model, return {sum(rewards):.1f}; last info {info}")

observations = np.array(observations)
fig, ax = plt.subplots(figsize=(6, 3))
ax.plot(np.arctan2(observations[:, 1], observations[:, 0]), label="θ [rad]")
ax.plot(observations[:, 2], label="θ̇ [rad/s]")
ax.set(xlabel="step in the model", title="a random policy, played in the learned model")
ax.legend()
fig.tight_layout()
