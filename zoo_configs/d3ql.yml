# D3QL (sb3_d3ql.D3QL) hyperparameters in rl-zoo3's format: `sb3-d3ql train --algo d3ql --env ID`.
#
# UAV entries: the best trial (#1, objective 0.3646 reward/slot) of a small real Optuna study,
#   sb3-d3ql train --algo d3ql --env UAVDataCollection-v0 -optimize --n-trials 12 -n 20000 \
#     --n-evaluations 2 --n-startup-trials 5 --num-threads 1 --seed 0 --no-optim-plots
# (TPE sampler, median pruner, objective = reward per slot of one 10 000-slot evaluation
# episode), stopped (wall-time limit, ~45 min) during trial #4, on a shared, overloaded 2-core
# machine; 4 complete trials of 20 000 training slots: 0.3626, 0.3646, 0.3246, 0.3626.
# At this budget no trial learned voluntary returns: every value is within noise of the
# always-lowest-speed baseline (0.363 on M_S), far below the exact optimum.
# Treat these as a starting point and rerun the study with a larger -n.
# M_T1 and M_T2 reuse the M_S values (not tuned on their own). n_timesteps is the paper's
# budget (1.5e5 slots), not the tuning budget.
#
# The UAV entries also declare the zoo hooks (docs/zoo.md):
# - env_wrapper: the episode statistic in reward per slot (the objective is eq. 5);
# - callback: the uav/ TensorBoard scalars.
UAVDataCollection-v0: &uav
  env_wrapper: sb3_d3ql.zoo.PerSlotEpisodeStatistics
  callback: sb3_d3ql.callbacks.UAVMetricsCallback
  n_timesteps: !!float 1.5e5
  policy: MlpPolicy
  learning_rate: !!float 3.85e-4
  gamma: 0.99977
  batch_size: 16
  buffer_size: 10000
  learning_starts: 0
  exploration_fraction: 0.313
  exploration_final_eps: 0.122
  target_update_interval: 345
  train_freq: 14
  gradient_steps: 3
  n_steps: 2
  double_q: true
  policy_kwargs: "dict(net_arch=[256, 256], dueling_aggregation='max')"

UAVDataCollectionTrajectory-v0: *uav

UAVDataCollectionArrival-v0: *uav

# CartPole-v1 (a sanity check outside the UAV domain): the best trial (#0, mean return 255.4 over
# 5 evaluation episodes) of a small real Optuna study,
#   sb3-d3ql train --algo d3ql --env CartPole-v1 -optimize --n-trials 6 -n 20000 \
#     --n-evaluations 2 --n-startup-trials 3 --num-threads 1 --seed 0 --no-optim-plots
# stopped (wall-time limit) after 2 complete trials (values 255.4, 17.4). n_timesteps = 5e4
# (the zoo's DQN CartPole budget), not the tuning budget (2e4).
CartPole-v1:
  n_timesteps: !!float 5e4
  policy: MlpPolicy
  learning_rate: !!float 5.91e-4
  gamma: 0.99557
  batch_size: 128
  buffer_size: 100000
  learning_starts: 1000
  exploration_fraction: 0.269
  exploration_final_eps: 0.114
  target_update_interval: 9091
  train_freq: 1
  gradient_steps: 1
  n_steps: 1
  double_q: false
  policy_kwargs: "dict(net_arch=[400, 300], dueling_aggregation='mean')"
