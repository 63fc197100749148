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
  double_q: true
  policy_kwargs: "dict(net_arch=[64, 64], dueling_aggregation='mean')"

UAVDataCollectionTrajectory-v0: *uav

UAVDataCollectionArrival-v0: *uav

CartPole-v1:
  n_timesteps: !!float 5e4
  policy: MlpPolicy
  learning_rate: !!float 2.3e-3
  batch_size: 64
  buffer_size: 100000
  learning_starts: 1000
  gamma: 0.99
  target_update_interval: 10
  train_freq: 256
  gradient_steps: 128
  exploration_fraction: 0.16
  exploration_final_eps: 0.04
  double_q: true
  policy_kwargs: "dict(net_arch=[256, 256], dueling_aggregation='mean')"
