# SB3 DQN on the UAV envs, for comparisons with D3QL: `sb3-d3ql train --algo dqn --env ID`.
#
# The best trial (#2, objective 0.3686 reward/slot) of a small real Optuna study with the zoo's
# own DQN sampler,
#   sb3-d3ql train --algo dqn --env UAVDataCollection-v0 -optimize --n-trials 8 -n 20000 \
#     --n-evaluations 2 --n-startup-trials 4 --num-threads 1 --seed 0 --no-optim-plots
# (TPE, median pruner, objective = reward per slot of one 10 000-slot evaluation episode),
# stopped (wall-time limit, ~45 min) during trial #7, on a shared, overloaded 2-core machine;
# trials of 20 000 training slots: 5 complete (0.3626, 0.3626, 0.3686, 0.3626, 0.3669), 2 pruned.
# As for D3QL, no trial beat the always-lowest-speed baseline (0.363) by more than noise.
# buffer_size and learning_starts are not in the zoo's DQN search space: fixed values below.
# M_T1 and M_T2 reuse the M_S values.
# n_timesteps is the paper's budget (1.5e5 slots), not the tuning budget.
UAVDataCollection-v0: &uav
  env_wrapper: sb3_d3ql.zoo.PerSlotEpisodeStatistics
  callback: sb3_d3ql.callbacks.UAVMetricsCallback
  n_timesteps: !!float 1.5e5
  policy: MlpPolicy
  learning_rate: !!float 6.25e-4
  gamma: 0.99046
  batch_size: 64
  buffer_size: 100000
  learning_starts: 1000
  exploration_fraction: 0.472
  exploration_final_eps: 0.0287
  target_update_interval: 126
  train_freq: 2
  gradient_steps: 1
  policy_kwargs: "dict(net_arch=[400, 300])"

UAVDataCollectionTrajectory-v0: *uav

UAVDataCollectionArrival-v0: *uav
