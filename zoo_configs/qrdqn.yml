# sb3-contrib QR-DQN on the UAV envs, for comparisons: `sb3-d3ql train --algo qrdqn --env ID`.
#
# The values of the tuned SB3 DQN entry (zoo_configs/dqn.yml, the best trial of a small real
# Optuna study) with QR-DQN's quantile head of 25 quantiles, so that the comparison in
# benchmarks/optimality.py differs from DQN only by the distributional loss.
# History: an earlier entry held trial #0 of an interrupted QR-DQN study (never completed:
# batch 512, 108 quantiles); its quantile loss (512 x 108 x 108 pairs) cost 271 ms per
# gradient step on this 2-core machine against 3.9 ms for the DQN entry, i.e. about 7.5 hours
# for 3e5 slots, so it could not be benchmarked; its one evaluation was the always-lowest-speed
# level (0.367 reward/slot), so nothing tuned was lost. Rerun the zoo's QR-DQN sampler with a
# real budget to tune it.
# M_T1 and M_T2 reuse the M_S values. n_timesteps is the paper's budget (1.5e5 slots).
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
  policy_kwargs: "dict(net_arch=[400, 300], n_quantiles=25)"

UAVDataCollectionTrajectory-v0: *uav

UAVDataCollectionArrival-v0: *uav
