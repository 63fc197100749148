# D3QL (sb3_d3ql.D3QL) hyperparameters in rl-zoo3's format: `sb3-d3ql train --algo d3ql --env ID`.
#
# UAV entries: the semi-MDP setting of the optimality-gap work (docs/RESULTS.md, "Closing the
# optimality gap"), not a tuned optimum. Per-slot D3QL/DQN settle on "always the lowest speed"
# (about 0.36 reward/slot, 63% of the exact optimum 0.5754): a small real Optuna study of the
# per-slot setting (12 trials requested, 4 complete at 20 000 steps, best 0.3646:
#   sb3-d3ql train --algo d3ql --env UAVDataCollection-v0 -optimize --n-trials 12 -n 20000 \
#     --n-evaluations 2 --n-startup-trials 5 --num-threads 1 --seed 0 --no-optim-plots)
# found nothing above it. What moved the learner off that plateau, measured by hand runs:
# - env_wrapper DecisionWrapper(segment=15): a speed is held for 15 m (3, 5 or 15 slots) and a
#   return spans its whole replenishment (no aliased (-1, -1, -1) states); the exact optimum
#   over such decisions is 0.5723 (99.5% of the per-slot optimum);
# - semi_mdp: bootstrap with gamma**slots, so the criterion stays per-slot discounted;
# - reward_offset 0.4 per slot (reward centering): Q-values near 0 instead of ~55, which the
#   target network reaches in far fewer updates (without it values stayed ~20% low);
# - env_kwargs random_start (exploring starts) for training only; rl-zoo's evaluation episodes
#   (sb3-d3ql train's default eval kwargs) start at s = 0, e = E.
# Session 2 screened single levers over 5 seeds at a 3e5-slot budget (docs/RESULTS.md):
# gradient_steps 2 -> 8 took the final-model ratio to the optimum from median 0.762 (2 of 5
# seeds >= 0.9) to 0.954 (0.938-0.979, 5 of 5; 90% after a median 167 000 slots); a longer
# exploration, a decaying learning rate, target updates every 1000 steps and al_alpha 0.5 each
# left all 5 seeds on the plateau. Runs are deterministic per seed:
#   sb3-d3ql train --algo d3ql --env UAVDataCollection-v0 --seed 0   -> ratio 0.979
# The budget is StopTrainingOnSlotBudget(300 000 slots), issue 8's; n_timesteps (2e4 decisions)
# is an upper bound (runs stop at 18 500-19 900 decisions) that also sets the exploration
# schedule (30% of it).
# n_timesteps counts decisions (about 15-20 slots each early in training, 8-15 later).
# M_T1 and M_T2 reuse the M_S values (not tuned on their own).
#
# The UAV entries also declare the zoo hooks (docs/zoo.md):
# - env_wrapper: ..., PerSlotEpisodeStatistics: the episode statistic in reward per slot (the
#   objective is eq. 5; SB3's Monitor sits inside the wrappers and sees every slot);
# - callback: the uav/ TensorBoard scalars (counted in slots under the DecisionWrapper).
UAVDataCollection-v0: &uav
  env_kwargs:
    random_start: true
    max_episode_steps: 300
  env_wrapper:
    - envs.wrappers.DecisionWrapper:
        segment: 15
        gamma: 0.99
        reward_offset: 0.4
    - sb3_d3ql.zoo.PerSlotEpisodeStatistics
  callback:
    - sb3_d3ql.callbacks.UAVMetricsCallback
    - sb3_d3ql.callbacks.StopTrainingOnSlotBudget:
        max_slots: 300000
  n_timesteps: !!float 2e4
  policy: MlpPolicy
  semi_mdp: true
  learning_rate: !!float 5e-4
  gamma: 0.99
  batch_size: 128
  buffer_size: 100000
  learning_starts: 1000
  exploration_fraction: 0.3
  exploration_final_eps: 0.02
  target_update_interval: 250
  train_freq: 1
  gradient_steps: 8
  double_q: true
  policy_kwargs: "dict(net_arch=[128, 128], dueling_aggregation='mean')"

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
