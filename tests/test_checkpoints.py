"""Network checkpoints: atomic write, safe read, one-line errors naming the file."""

from __future__ import annotations

import pytest
import torch

from hands.checkpoints import read_checkpoint, write_checkpoint
from hands.errors import HandsError


def _build(ckpt: dict) -> torch.nn.Linear:
    net = torch.nn.Linear(int(ckpt["model"]["n"]), 2)
    net.load_state_dict(ckpt["state_dict"], strict=True)
    return net


def test_round_trip_and_extra_entries(tmp_path):
    net = torch.nn.Linear(3, 2)
    path = write_checkpoint(tmp_path / "a" / "net.pt", "test.net/1", {"n": 3}, net, image_px=64)
    assert path.is_file() and not list(path.parent.glob("*.tmp*"))  # renamed into place
    back = read_checkpoint(path, "test.net/1", "test network", _build)
    assert torch.equal(back.weight, net.weight) and torch.equal(back.bias, net.bias)
    assert read_checkpoint(path, "test.net/1", "test network", lambda c: c["image_px"]) == 64


def test_bad_checkpoints_are_one_line_naming_the_file(tmp_path):
    with pytest.raises(HandsError, match=r"none.pt: test network checkpoint not found"):
        read_checkpoint(tmp_path / "none.pt", "test.net/1", "test network", _build)
    other = write_checkpoint(tmp_path / "other.pt", "other.net/1", {"n": 3}, torch.nn.Linear(3, 2))
    with pytest.raises(HandsError, match=r"other.pt: not a readable test network checkpoint \(not a test.net/1"):
        read_checkpoint(other, "test.net/1", "test network", _build)
    corrupt = tmp_path / "corrupt.pt"
    corrupt.write_bytes(b"\x00not a torch file")
    with pytest.raises(HandsError, match=r"corrupt.pt: not a readable test network checkpoint") as e:
        read_checkpoint(corrupt, "test.net/1", "test network", _build)
    assert "\n" not in str(e.value)
    wrong = write_checkpoint(tmp_path / "wrong.pt", "test.net/1", {"n": 4}, torch.nn.Linear(3, 2))
    with pytest.raises(HandsError, match=r"wrong.pt: not a readable test network checkpoint \(Error"):
        read_checkpoint(wrong, "test.net/1", "test network", _build)  # state dict of another size
