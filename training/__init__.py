"""Offline training of the paper's RL controller: reward, batched environment, PPO, evaluation.

``training`` imports only the pure cores of the project (``protocol``, ``onboard.observation``,
``onboard.action``, ``onboard.policy``, ``onboard.controllers``, ``sim_bridge.params``,
``sim_bridge.physics``), never a process shell (see ``tests/test_architecture.py``).

Modules:
    reward: the paper's reward as named terms (numpy, batched).
    env: batched quadrotor dynamics matching ``sim_bridge.physics.VehicleSim`` and the vector env.
    ppo: the compact single-file PPO trainer (``canopy train``).
    evaluate: flies a policy in the PyBullet vehicle (``canopy eval``); the trainer's
        batched check.
    bars: the precision bars, defined once.
    run_log: the trainer's CSV logs and reward plot.
    bench: throughput of the batched env beside PyBullet.
    gym: the gymnasium views: the batched env as a ``VectorEnv``, the single envs registered
        as ``canopy/CrazyflieHover-v0`` and ``canopy/CrazyflieTrack-v0`` on import.
    sb3_adapter, compare_sb3: Stable-Baselines3 PPO on the same env, against ``ppo``
        (optional extra ``sb3``).
"""
