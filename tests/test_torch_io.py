"""sim.torch_io: checkpoint bytes depend on contents only; wall-clock columns round-trip via the log."""
import csv
import io
import sys

import torch

from sim.torch_io import torch_bytes, untimed, with_logged


def test_bytes_do_not_depend_on_object_identity():
    w = torch.arange(6.0)
    shared = "none"  # one string object used twice, against two equal but distinct objects
    a = {"w": w, "cfg": {"whitening": shared, "pool": shared}}
    b = {"w": w.clone(), "cfg": {"whitening": "".join(["no", "ne"]), "pool": "".join(["n", "one"])}}
    assert a["cfg"]["whitening"] is a["cfg"]["pool"] and b["cfg"]["whitening"] is not b["cfg"]["pool"]
    assert torch_bytes(a) == torch_bytes(b)
    buf = io.BytesIO()
    torch.save(a, buf)  # plain torch.save memoizes by identity: the control differs
    buf2 = io.BytesIO()
    torch.save(b, buf2)
    assert buf.getvalue() != buf2.getvalue()
    back = torch.load(io.BytesIO(torch_bytes(a)), weights_only=True)
    assert torch.equal(back["w"], w) and back["cfg"] == a["cfg"]
    x = torch.zeros(4)
    back = torch.load(io.BytesIO(torch_bytes({"a": x, "b": x[1:]})), weights_only=True)  # one storage
    back["a"][2] = 5.0
    assert back["b"][1] == 5.0


def test_untimed_and_with_logged(tmp_path):
    rows = [{"epoch": 1, "loss": 0.5, "seconds": 2.5}, {"epoch": 2, "loss": 0.4, "seconds": 1.25}]
    stored = untimed(rows, ("seconds",))
    assert stored == [{"epoch": 1, "loss": 0.5}, {"epoch": 2, "loss": 0.4}]
    log = tmp_path / "log.csv"
    with open(log, "w", newline="") as f:
        w = csv.DictWriter(f, ["epoch", "loss", "seconds"])
        w.writeheader()
        w.writerow(rows[0])  # epoch 2 never logged
    assert with_logged(stored, log, "epoch", ("seconds",)) == [
        {"epoch": 1, "loss": 0.5, "seconds": 2.5}, {"epoch": 2, "loss": 0.4, "seconds": None}]
    assert with_logged(stored, tmp_path / "missing.csv", "epoch", ("seconds",))[0]["seconds"] is None
    assert "torch" in sys.modules  # (this test imports torch itself; sim.torch_io imports it lazily)
