# sb3-contrib QR-DQN on the UAV envs, for comparisons: `sb3-d3ql train --algo qrdqn --env ID`.
#
# From a real but interrupted Optuna study with the zoo's own QR-DQN sampler,
#   sb3-d3ql train --algo qrdqn --env UAVDataCollection-v0 -optimize --n-trials 5 -n 10000 \
#     --n-evaluations 2 --n-startup-trials 3 --num-threads 1 --seed 0 --no-optim-plots
# stopped (wall-time limit, ~30 min on a shared, overloaded 2-core machine) before any trial
# completed: these are the params of trial #0, whose one intermediate evaluation (after 5000
# training slots) scored 0.3667 reward/slot over a 10 000-slot episode, i.e. the
# always-lowest-speed baseline (0.363). NOT a tuned optimum: rerun the study with a real budget.
# buffer_size and learning_starts are not in the zoo's search space: fixed values below.
# M_T1 and M_T2 reuse the M_S values. n_timesteps is the paper's budget (1.5e5 slots).
UAVDataCollection-v0: &uav
  env_wrapper: sb3_d3ql.zoo.PerSlotEpisodeStatistics
  callback: sb3_d3ql.callbacks.UAVMetricsCallback
  n_timesteps: !!float 1.5e5
  policy: MlpPolicy
  learning_rate: !!float 2.44e-4
  gamma: 0.99771
  batch_size: 512
  buffer_size: 100000
  learning_starts: 1000
  exploration_fraction: 0.219
  exploration_final_eps: 0.129
  target_update_interval: 6353
  train_freq: 6
  gradient_steps: 2
  policy_kwargs: "dict(net_arch=[64, 64], n_quantiles=108)"

UAVDataCollectionTrajectory-v0: *uav

UAVDataCollectionArrival-v0: *uav
