# Not tuned: the paper's values (Section V: beta = 0.1, zeta = 0.9, epsilon 1 -> 0.01, 1.5e5 slots).
UAVDataCollection-v0: &uav
  env_wrapper: sb3_d3ql.zoo.PerSlotEpisodeStatistics
  callback: sb3_d3ql.common.callbacks.UAVMetricsCallback
  n_timesteps: !!float 1.5e5
  policy: TabularPolicy
  learning_rate: 0.1
  gamma: 0.9
  exploration_initial_eps: 1.0
  exploration_final_eps: 0.01

UAVDataCollectionTrajectory-v0: *uav

UAVDataCollectionArrival-v0: *uav
