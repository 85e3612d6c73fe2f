"""Weights are data, never code: a crafted weights file (a pickle whose payload makes a folder)
is refused at every place a user can hand one over, and its payload never runs."""

import os
import pickle

import pytest
import torch

from challencap_blender.cli import main
from challencap_blender.core.hybridnet.network import WEIGHTS_FORMAT, load_data_only, load_generator, read_weights


class _Payload:
    """Unpickling this calls os.makedirs(target): the "attack" leaves a folder behind."""

    def __init__(self, target):
        self.target = str(target)

    def __reduce__(self):
        return os.makedirs, (self.target,)


@pytest.fixture
def crafted(tmp_path):
    """(torch-format file, plain-pickle file, the folder their payload would make)."""
    target = tmp_path / "payload-ran"
    evil = tmp_path / "evil.pt"
    torch.save({"format": WEIGHTS_FORMAT, "generator": _Payload(target), "config": {}}, evil)
    plain = tmp_path / "evil.pkl"
    plain.write_bytes(pickle.dumps({"format": WEIGHTS_FORMAT, "generator": _Payload(target)}))
    assert not target.exists()
    return evil, plain, target


def test_loading_a_crafted_weights_file_never_runs_its_payload(crafted):
    evil, plain, target = crafted
    for path in (evil, plain):
        with pytest.raises(ValueError, match="not a readable HybridNet weights file") as info:
            load_generator(path)
        assert "\n" not in str(info.value)
        with pytest.raises(ValueError, match="not a readable"):
            read_weights(path)
        with pytest.raises(ValueError, match="training checkpoint"):
            load_data_only(path, "training checkpoint")  # what the trainer's --resume reads
    assert not target.exists()


def test_capture_refuses_crafted_weights_before_any_work(crafted, tmp_path, capsys):
    evil, _, target = crafted
    out = tmp_path / "out"
    assert main(["capture", "--demo", "--weights", str(evil), "--out", str(out), "--no-blender", "--quiet"]) == 2
    err = capsys.readouterr().err
    assert "not a readable HybridNet weights file" in err and len(err.strip().splitlines()) == 1
    assert not target.exists() and not (out / "motion.npz").exists()


def test_a_trainer_checkpoint_that_is_crafted_stops_the_resume_without_running(crafted, tmp_path):
    from challencap_blender.training import train as training

    evil, _, target = crafted
    trainer = object.__new__(training._Trainer)  # only what _restore reads
    trainer.ckpt, trainer.device = evil, "cpu"
    with pytest.raises(ValueError, match="training checkpoint"):
        trainer._restore()
    assert not target.exists()
