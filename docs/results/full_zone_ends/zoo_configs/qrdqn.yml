# Not tuned: the tuned DQN values (zoo_configs/dqn.yml) with 25 quantiles.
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
  policy_kwargs: "dict(net_arch=[400, 300], n_quantiles=25)"

UAVDataCollectionTrajectory-v0: *uav

UAVDataCollectionArrival-v0: *uav
