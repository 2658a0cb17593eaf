"""Watching a trained policy: r3l eval and load_policy."""

from __future__ import annotations

import pytest
from PIL import Image

import r3l_torchrl
from r3l_torchrl.cli import main
from r3l_torchrl.train import TrainConfig, evaluate, train


@pytest.mark.parametrize("algo", ["trpo", "ddpg"])
def test_eval_prints_the_runs_return_and_writes_a_gif(tmp_path, capsys, algo):
    out = tmp_path / "run"
    summary = train(TrainConfig(out=str(out), algo=algo, total_timesteps=3000, n_demos=1, bc_steps=50,
                                num_envs=10, eval_every=1, eval_episodes=5, ddpg_warmup=500,
                                wandb="disabled", progress=False))
    actor = r3l_torchrl.load_policy(out)  # the TorchRL actor, as the run built it
    again = evaluate(actor, summary["task"], 5, 10_000)
    assert again["return"] == pytest.approx(summary["final_eval_return"])  # the run's own evaluation
    gif = tmp_path / "episode.gif"
    assert main(["eval", str(out), "--episodes", "5", "--video", str(gif)]) == 0
    printed = capsys.readouterr().out
    assert f"return {summary['final_eval_return']:.1f}" in printed and "frames in" in printed
    assert Image.open(gif).n_frames > 1


def test_eval_of_an_unfinished_or_missing_run_is_one_line(tmp_path):
    with pytest.raises(SystemExit, match="not found"):
        main(["eval", str(tmp_path / "nothing")])
    with pytest.raises(SystemExit):
        main(["eval", str(tmp_path), "--video", "x.mp4"])
