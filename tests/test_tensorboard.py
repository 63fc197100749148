"""TensorBoard: ``sb3-d3ql train --tensorboard-log`` writes SB3's scalars and the UAV scalars."""

from __future__ import annotations

import numpy as np
import pytest
import yaml
from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

from sb3_d3ql.zoo.train import main

SB3_TAGS = {
    "rollout/ep_rew_mean",
    "rollout/ep_len_mean",
    "rollout/exploration_rate",
    "time/fps",
    "train/loss",
    "train/learning_rate",
}
UAV_TAGS = {
    "uav/average_reward",
    "uav/throughput",
    "uav/energy_per_slot",
    "uav/voluntary_returns",
    "uav/forced_returns",
    "uav/slots",
}


@pytest.mark.slow
def test_training_writes_sb3_and_uav_scalars(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    # A per-slot entry of its own, independent of the values in zoo_configs/d3ql.yml
    conf = tmp_path / "d3ql.yml"
    conf.write_text(
        yaml.safe_dump(
            {
                "UAVDataCollection-v0": {
                    "env_wrapper": "sb3_d3ql.zoo.PerSlotEpisodeStatistics",
                    "callback": "sb3_d3ql.common.callbacks.UAVMetricsCallback",
                    "n_timesteps": 2000,
                    "policy": "MlpPolicy",
                    "learning_starts": 200,
                    "train_freq": 4,
                }
            }
        )
    )
    # A per-slot entry (the shipped one trains through the DecisionWrapper, whose steps are
    # decisions of several slots): the zoo hooks of the shipped entry, DQN-style settings.
    (tmp_path / "d3ql.yml").write_text(
        "UAVDataCollection-v0:\n"
        "  env_wrapper: sb3_d3ql.zoo.PerSlotEpisodeStatistics\n"
        "  callback: sb3_d3ql.common.callbacks.UAVMetricsCallback\n"
        "  n_timesteps: 2000\n  policy: MlpPolicy\n  gamma: 0.99\n  train_freq: 4\n"
    )
    # One dump per 1000-slot episode (--log-interval 1): steps 1000 and 2000
    main(
        [
            "--algo", "d3ql", "--env", "UAVDataCollection-v0", "-n", "2000",
            "--conf-file", "d3ql.yml",
            "--tensorboard-log", "tb", "--log-interval", "1", "--eval-freq", "-1",
            "--seed", "0", "--conf-file", str(conf), "--verbose", "0",
        ]
    )  # fmt: skip
    runs = sorted((tmp_path / "tb" / "UAVDataCollection-v0").iterdir())
    assert [run.name for run in runs] == ["D3QL_1"]
    events = EventAccumulator(str(runs[0]))
    events.Reload()
    tags = set(events.Tags()["scalars"])
    assert tags >= SB3_TAGS | UAV_TAGS

    def series(tag):
        scalars = events.Scalars(tag)
        return [s.step for s in scalars], np.array([s.value for s in scalars])

    steps, slots = series("uav/slots")
    assert steps == [1000, 2000]
    np.testing.assert_array_equal(slots, [1000, 1000])  # each window = one episode
    for tag in UAV_TAGS | {"rollout/ep_rew_mean"}:
        assert series(tag)[0] == [1000, 2000], tag
    # The first window is the first episode: both statistics are its reward per slot
    # (rollout/ep_rew_mean is per slot through PerSlotEpisodeStatistics)
    _, per_slot = series("uav/average_reward")
    _, ep_rew_mean = series("rollout/ep_rew_mean")
    assert ep_rew_mean[0] == pytest.approx(per_slot[0], abs=1e-5)
    assert ep_rew_mean[1] == pytest.approx(per_slot.mean(), abs=1e-5)  # mean of 2 episodes
    _, throughput = series("uav/throughput")
    _, energy = series("uav/energy_per_slot")
    assert np.all((throughput >= 0) & (throughput <= 1))  # at most 1 packet per slot
    assert np.all((energy >= 0) & (energy <= 4))  # at most 4 units per slot (top speed)
