UAVDataCollection-v0: &uav
  env_wrapper: sb3_d3ql.zoo.PerSlotEpisodeStatistics
  callback: sb3_d3ql.callbacks.UAVMetricsCallback
  n_timesteps: !!float 1.5e5
  policy: MlpPolicy
  learning_rate: !!float 1e-4
  gamma: 0.99
  batch_size: 64
  buffer_size: 100000
  learning_starts: 1000
  exploration_fraction: 0.3
  exploration_final_eps: 0.01
  target_update_interval: 1000
  train_freq: 4
  gradient_steps: 1
  policy_kwargs: "dict(net_arch=[64, 64], n_quantiles=50)"

UAVDataCollectionTrajectory-v0: *uav

UAVDataCollectionArrival-v0: *uav
