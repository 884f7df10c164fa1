"""lab.detection.distributed: 2 gloo processes on the CPU train as 1 process does, and only rank 0 writes."""

from __future__ import annotations

import copy
import json
import os
import sys
import time
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).parent))
from _tiny_coco import make_tiny_coco  # noqa: E402

from lab import detection as D  # noqa: E402
from lab.config import load_params  # noqa: E402
from lab.detection import distributed as dist_mod  # noqa: E402
from lab.params import load_config  # noqa: E402

#: the 2-process run against the 1-process run on the same global batch (the same 2 images, the same
#: initial weights, no flip / photometric draw, every anchor and proposal in the losses, GroupNorm): the
#: first step's total loss (Detectron-2 averages it over the ranks) within REL_LOSS, the weights' update
#: after 2 steps within REL_UPDATE of its norm. Measured on the 2-core EPYC: 7e-4 and 0.041 (cosine 1.000).
#: What is left is Detectron-2's per-process normalisers (box / mask / key-point losses average over one
#: rank's ROIs, DDP then averages the ranks' gradients), not noise.
REL_LOSS = 0.01
REL_UPDATE = 0.10

_RECORD: dict = {}  # per process: paths written under the watched folder


def _audit(event, args):
    root = _RECORD.get("root")
    if root is None:
        return
    if event == "open" and args[0] is not None and isinstance(args[0], (str, Path)):
        mode, flags = args[1], args[2] or 0
        writing = any(c in mode for c in "wax+") if mode else bool(flags & (os.O_WRONLY | os.O_RDWR | os.O_CREAT))
        if writing and str(args[0]).startswith(root):
            _RECORD["writes"].append(str(args[0]))
    elif event in ("os.rename", "os.replace", "os.mkdir", "os.remove") and str(args[0]).startswith(root):
        _RECORD["writes"].append(f"{event} {args[0]}")


def _probe_worker(probe_dir, cfg, *args):
    """The lab's ``_train_worker`` in each rank, with its trainer recorded: the images its loader gave,
    the initial and final weights, and every file it wrote under OUTPUT_DIR (an audit hook)."""
    import importlib

    import torch
    from detectron2.utils import comm

    T = importlib.import_module("lab.detection.train")
    if "hooked" not in _RECORD:
        sys.addaudithook(_audit)
        _RECORD["hooked"] = True
    _RECORD.update(root=str(cfg.OUTPUT_DIR), writes=[])
    seen, trainers = [], []
    base = T.trainer_class

    def recording_class():
        cls = base()

        class Recording(cls):
            def __init__(self, c):
                super().__init__(c)
                trainers.append(self)
                self.initial = {k: v.detach().clone() for k, v in _unwrap(self.model).state_dict().items()}

            @classmethod
            def build_train_loader(klass, c):
                for batch in super().build_train_loader(c):
                    seen.append([d["file_name"] for d in batch])
                    yield batch

        return Recording

    T.trainer_class = recording_class
    try:
        T._train_worker_real(cfg, *args)
    finally:
        T.trainer_class = base
        writes, _RECORD["root"] = _RECORD["writes"], None
    tr = trainers[-1]
    final = _unwrap(tr.model).state_dict()
    torch.save({"rank": comm.get_rank(), "world_size": comm.get_world_size(), "seen": seen[:int(tr.iter) + 1],
                "writes": writes, "initial": tr.initial, "final": {k: v.detach().clone() for k, v in final.items()}},
               Path(probe_dir) / f"rank{comm.get_rank()}_of_{comm.get_world_size()}.pth")


def _unwrap(model):
    return getattr(model, "module", model)


@pytest.fixture(scope="module")
def tiny_set(tmp_path_factory):
    """4 tiny images registered, and the RegNetY-400MF-FPN test config training on them (global batch 2)."""
    from lab.datasets import register_coco_split

    root = tmp_path_factory.mktemp("dist")
    js = make_tiny_coco(root / "imgs", n_images=4)
    ds = register_coco_split("tiny_dist_train", js, "/")
    params = copy.deepcopy(load_params("detection"))
    from test_detection import TINY  # the 128-px test profile

    params.update(profile="test", seed=1, profiles={"test": {**TINY, "precision": "fp32", "memory_format": "contiguous"}},
                  augment={"brightness": [], "contrast": []})
    base = D.build_config("RegNetY-400MF-FPN", load_config(D.DetectionConfig, params, section="detection"), dataset=None,
                          overrides={"DATASETS.TRAIN": (ds,), "SOLVER.IMS_PER_BATCH": 2, "DATALOADER.NUM_WORKERS": 0,
                                     "STRAWBERRY.NUM_THREADS": 1,
                                     # no random draw that a rank makes from its own stream: no flip, every
                                     # anchor and every proposal in the losses (no sampling)
                                     "INPUT.RANDOM_FLIP": "none", "MODEL.RPN.BATCH_SIZE_PER_IMAGE": 1 << 20,
                                     "MODEL.ROI_HEADS.BATCH_SIZE_PER_IMAGE": 1 << 12}, output_dir=root / "unused")
    return {"root": root, "base": base, "dataset": ds, "registrations": [(ds, str(js), "/")]}


@pytest.fixture(scope="module")
def runs(tiny_set):
    """The tiny model trained 2 iterations on a global batch of 2 images: in 1 process, in 2 gloo processes."""
    import importlib

    import torch

    T = importlib.import_module("lab.detection.train")
    root, base, ds = tiny_set["root"], tiny_set["base"], tiny_set["dataset"]
    js = Path(tiny_set["registrations"][0][1])
    out = {}
    T._train_worker_real = T._train_worker
    try:
        for n in (1, 2):
            cfg = base.clone()
            cfg.defrost()
            cfg.OUTPUT_DIR = str(root / f"n{n}")
            cfg.freeze()
            probe = root / f"probe{n}"
            probe.mkdir()
            # every rank runs the probe around the real worker (train() looks _train_worker up when called)
            T._train_worker = _probe_bound(probe)
            t0 = time.perf_counter()
            D.train(cfg, num_processes=n, registrations=[(ds, str(js), "/")])
            print(f"{n} process(es): {time.perf_counter() - t0:.1f} s")
            out[n] = {"dir": Path(cfg.OUTPUT_DIR),
                      "ranks": [torch.load(probe / f"rank{r}_of_{n}.pth", weights_only=False) for r in range(n)]}
    finally:
        T._train_worker = T._train_worker_real
        del T._train_worker_real
    return out


class _probe_bound:  # noqa: N801 -- picklable partial(_probe_worker, probe_dir)
    def __init__(self, probe_dir):
        self.probe_dir = str(probe_dir)

    def __call__(self, *args):
        import importlib

        T = importlib.import_module("lab.detection.train")
        if not hasattr(T, "_train_worker_real"):  # a spawned rank: its module is unpatched
            T._train_worker_real = T._train_worker
        _probe_worker(self.probe_dir, *args)


def test_backend_and_torchrun_env():
    assert dist_mod.backend_for("cpu") == "gloo" and dist_mod.backend_for("cuda:0") == "nccl"
    assert dist_mod.torchrun_env({"RANK": "3", "WORLD_SIZE": "4"})["local_rank"] == 3
    with pytest.raises(ValueError, match="num_processes must be"):
        dist_mod.launch(print, 0)


def test_train_needs_one_process_count(tmp_path):
    from detectron2.config import get_cfg

    cfg = get_cfg()
    cfg.OUTPUT_DIR = str(tmp_path)
    with pytest.raises(TypeError, match="num_processes"):
        D.train(cfg)
    with pytest.raises(ValueError, match="disagree"):
        D.train(cfg, num_processes=2, num_gpus=1)


def test_both_ranks_ran_on_disjoint_shards_of_the_global_batch(runs):
    one, two = runs[1]["ranks"], runs[2]["ranks"]
    assert [r["rank"] for r in two] == [0, 1] and all(r["world_size"] == 2 for r in two)
    assert all(len(r["seen"]) == 2 and all(len(b) == 1 for b in r["seen"]) for r in two)  # 2 steps, 1 image each
    for step in range(2):  # rank r takes every 2nd index from r of the shared seeded stream: 1 process's batch
        assert sorted(two[0]["seen"][step] + two[1]["seen"][step]) == sorted(one[0]["seen"][step])


def test_weights_agree_across_ranks_and_moved(runs):
    import torch

    r0, r1 = runs[2]["ranks"]
    assert all(torch.equal(r0["initial"][k], r1["initial"][k]) for k in r0["initial"])
    assert all(torch.equal(r0["final"][k], r1["final"][k]) for k in r0["final"])
    moved = [k for k in r0["final"] if not torch.equal(r0["final"][k], r0["initial"][k])]
    assert len(moved) > 10
    saved = torch.load(runs[2]["dir"] / "model_final.pth", map_location="cpu", weights_only=False)["model"]
    assert all(torch.equal(torch.as_tensor(saved[k]), r0["final"][k]) for k in r0["final"])


def test_only_rank_0_wrote(runs):
    r0, r1 = runs[2]["ranks"]
    assert r1["writes"] == []
    assert any(w.endswith("model_final.pth") for w in r0["writes"])
    names = {p.name for p in runs[2]["dir"].iterdir()}
    # the same files as one process writes (log.txt: Detectron-2's logger writes it only where no earlier test of
    # this pytest process set the logger up, as the spawned ranks always do)
    assert names - {"log.txt"} == {p.name for p in runs[1]["dir"].iterdir()} - {"log.txt"}
    assert {"model_final.pth", "metrics.json", "schedule.json", "losses.csv", "config.yaml"} <= names


def test_two_processes_match_one_on_the_same_global_batch(runs):
    import torch

    h1, h2 = (json.loads((runs[n]["dir"] / "loss_history.json").read_text()) for n in (1, 2))
    l1, l2 = h1["total_loss"][0][1], h2["total_loss"][0][1]
    assert np.isfinite(l2) and l2 == pytest.approx(l1, rel=REL_LOSS)
    one, two = runs[1]["ranks"][0], runs[2]["ranks"][0]
    assert all(torch.equal(one["initial"][k], two["initial"][k]) for k in one["initial"])
    keys = [k for k in one["final"] if one["final"][k].is_floating_point()]
    d1 = torch.cat([(one["final"][k] - one["initial"][k]).flatten() for k in keys])
    d2 = torch.cat([(two["final"][k] - two["initial"][k]).flatten() for k in keys])
    rel = float((d2 - d1).norm() / d1.norm())
    print(f"1 vs 2 processes: step-1 total loss {l1:.4f} / {l2:.4f}; update difference {rel:.3f} of its norm, "
          f"cosine {float(torch.nn.functional.cosine_similarity(d1, d2, dim=0)):.3f}")
    assert rel < REL_UPDATE


@pytest.mark.slow
def test_two_processes_evaluate_periodically_and_after_training(tiny_set, tmp_path):
    """The val evaluations (best checkpoint hook) and the final evaluation in 2 ranks: rank 0 writes the COCO
    results of every image; the kept weights are the same on both ranks (rank 0's, broadcast)."""
    cfg = _dist_cfg(tiny_set, tmp_path)
    D.train(cfg, num_processes=2, registrations=tiny_set["registrations"], final_eval=tiny_set["dataset"],
            val_results=tiny_set["dataset"])
    results = json.loads((tmp_path / "eval" / "inference" / "coco_instances_results.json").read_text())
    assert {r["image_id"] for r in results} <= {1, 2, 3, 4}
    schedule = json.loads((tmp_path / "eval" / "schedule.json").read_text())
    assert schedule["iterations_trained"] == 2 and schedule["kept"] in ("best", "last")
    assert (tmp_path / "eval" / "inference_val" / "coco_instances_results.json").is_file()
    assert not [p for p in (tmp_path / "eval").rglob("*rank*")]


def _dist_cfg(tiny_set, tmp_path):
    cfg = tiny_set["base"].clone()
    cfg.defrost()
    cfg.OUTPUT_DIR = str(tmp_path / "eval")
    cfg.DATASETS.TEST = (tiny_set["dataset"],)
    cfg.TEST.EVAL_PERIOD = 2  # one val evaluation (after the last step) and its best-checkpoint check
    cfg.freeze()
    return cfg
