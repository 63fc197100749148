# D3QL (sb3_d3ql.D3QL) hyperparameters in rl-zoo3's format: `sb3-d3ql train --algo d3ql --env ID`.
#
# UAV entries: 15-m decisions that also end at the end of their zone (envs.wrappers.
# DecisionWrapper with zone_ends, learned as a semi-MDP; the saved model replays them per slot),
# exploring starts, a budget of 1.5e5 training slots. One set of
# values for every UAV id and every config override, none of them a number of one setting:
# - the reward per slot taken from every sample in the targets (R - rho D + gamma^k Q) is rho,
#   the reward rate of the greedy training decisions (GreedyRewardRate, SMART), measured in the
#   setting being learned;
# - 0.27 gradient steps per training slot (GradientStepsPerSlot), whatever a decision lasts;
# - exploration and prioritized replay's beta run over the slot budget (progress: true);
# - gamma 0.998 per slot;
# - each observation dimension encoded by 21 Gaussian radial basis functions over [-1, 1]
#   (RBFFeaturesExtractor: 10 m apart in x and y, E / 10 in energy) before the network;
# - the model training returns is the best of its snapshots (GreedyEvaluationSnapshot): every
#   10 000 training slots and at the end, the greedy policy plays 10 000 slots from (0, E) of the
#   setting in a separate env (simulated slots outside the budget; the training is that of the
#   entry without it).
# Chosen in the robust-learner screen (docs/results/screens/robust.md, option set
# smart_gps_slotprog_g998_rbf21_best_ze: M_S, M_T2, t_b=40, p3=0.1, v_r=4, E=800 on seeds 0, 1).
# The other values are the best trial (#28, rounded to 4 digits) of the Optuna study of the
# `paper`-run entry's values (docs/results/tune/, docs/RESULTS.md "Where the entry's values come from").
# n_timesteps caps the decisions; the slot budget ends training first wherever the decisions
# average 3 slots or more (1.5e5 / 5e4).
UAVDataCollection-v0: &uav
  env_kwargs:
    random_start: true
    max_episode_steps: 300
  env_wrapper:
    - envs.wrappers.DecisionWrapper:
        segment: 15
        zone_ends: true
    - sb3_d3ql.zoo.PerSlotEpisodeStatistics
  callback:
    - sb3_d3ql.common.callbacks.UAVMetricsCallback
    - sb3_d3ql.common.callbacks.StopTrainingOnSlotBudget:
        max_slots: 150000
        progress: true
    - sb3_d3ql.common.reward_rate.GreedyRewardRate:
        horizon: 20000
    - sb3_d3ql.common.callbacks.GradientStepsPerSlot:
        per_slot: 0.27
    - sb3_d3ql.experiments.greedy_snapshot.GreedyEvaluationSnapshot:
        every_slots: 10000
        n_slots: 10000
  n_timesteps: !!float 5e4
  policy: MlpPolicy
  semi_mdp: true
  prioritized_replay: true
  reward_centering: true
  centering_step_size: 0.0
  learning_rate: !!float 2.877e-4
  gamma: 0.998
  batch_size: 256
  buffer_size: 100000
  learning_starts: 1000
  exploration_fraction: 0.1134
  exploration_final_eps: 0.02053
  target_update_interval: 100
  train_freq: 1
  gradient_steps: 4
  double_q: true
  policy_kwargs: "dict(net_arch=[128, 128], dueling_aggregation='mean',
    features_extractor_class=RBFFeaturesExtractor, features_extractor_kwargs=dict(n_centers=21))"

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
