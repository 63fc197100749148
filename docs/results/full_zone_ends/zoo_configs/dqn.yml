# Best trial (0.3686/slot) of: sb3-d3ql train --algo dqn --env UAVDataCollection-v0 -optimize \
#   --n-trials 8 -n 20000 --n-evaluations 2 --n-startup-trials 4 --num-threads 1 --seed 0 --no-optim-plots
UAVDataCollection-v0: &uav
  env_wrapper: sb3_d3ql.zoo.PerSlotEpisodeStatistics
  callback: sb3_d3ql.common.callbacks.UAVMetricsCallback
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
