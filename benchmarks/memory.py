"""Peak memory of training: RSS at the demo and bench presets, and activation memory at the
nuScenes preset.

    .venv/bin/python benchmarks/memory.py                     # the full run (about 8 min on the shared 2 cores)
    .venv/bin/python benchmarks/memory.py --quick             # demo/concat 3 steps + nuScenes concat at half size
    .venv/bin/python benchmarks/memory.py --parts train --presets demo --fusions concat,contrastalign --steps 10
    .venv/bin/python benchmarks/memory.py --parts nuscenes --nuscenes-scale 0.5   # smaller images, extrapolated
    .venv/bin/python benchmarks/memory.py --parts nuscenes --device cuda          # on a GPU

Every measurement runs in a fresh subprocess (this script re-invoked with ``--child``), so one
run's peak cannot hide in another's, with one torch thread (``torch.set_num_threads(1)``).

1. **Training RSS** (``--parts train``), per preset (``demo``: the default config; ``bench``:
   ``conf/preset/bench.yaml``, with a fresh temporary sample cache as ``train_throughput.py``
   gives it) x fusion. The child builds the dataset, model, AdamW + one-cycle schedule and the
   real ``Trainer`` exactly as ``train_throughput.py`` does (its ``build``), with the preset's
   ``trainer.num_workers`` and batch size, and runs ``--steps`` optimiser steps. Reported:
   - ``main``: the training process's peak RSS, ``getrusage(RUSAGE_SELF).ru_maxrss``;
   - ``workers``: ``getrusage(RUSAGE_CHILDREN).ru_maxrss`` after the workers have been joined.
     Linux reports the largest single child there, so the upper bound of the two together is
     ``main + num_workers * workers``. It is an upper bound because a forked worker's RSS also
     counts the pages it still shares copy-on-write with the main process;
   - ``PSS``: the proportional set size (shared pages split between the processes sharing them,
     ``/proc/<pid>/smaps_rollup``) of the main process plus its workers, sampled after every
     step; its maximum is the machine memory the run really held at the step boundaries (a
     lower bound of the true peak, which can fall between samples);
   - ``import``: the child's RSS after importing torch and the library, before anything is built.
   The issue's target is <= 4 GB (4e9 bytes) for the demo; the ratio printed is upper / target.
2. **Activation memory at the nuScenes preset** (``--parts nuscenes``): ``preset=nuscenes``
   (256 x 704 images, Swin-T, 180 x 180 BEV), batch 1 (the first training sample of the
   synthetic world at those sizes, augmented as in training; ``--nuscenes-root`` reads a real
   nuScenes folder instead), one training step of each fusion in ``--nuscenes-fusions``:
   - ``saved``: the bytes of the tensors autograd saves for backward during the forward
     (``torch.autograd.graph.saved_tensors_hooks``), counted once per storage (by its
     ``data_ptr``, so views of one tensor count once, at the size of the whole storage they keep
     alive), parameters excluded; split by the detector part whose forward saved them
     (``losses`` is the loss computation and the detector's glue outside the parts);
   - ``params``, ``grads`` (one per trainable parameter), ``AdamW`` (2 x params: its two moments)
     and ``buffers``; ``estimate`` = the sum of all of these, the memory one step needs beyond
     transient workspace;
   - on CPU, the peak RSS increase over the RSS just before the forward (the kernel's peak
     counter is reset there, ``/proc/self/clear_refs``), after the forward, the backward and the
     optimiser step (the step allocates the AdamW state on its first call);
   - with ``--device cuda``: ``torch.cuda.max_memory_allocated`` over the memory allocated
     before the forward (parameters and batch), after the same three stages.
   ``--nuscenes-scale s`` < 1 renders the images at s times the height and width (rounded to a
   multiple of 32), for a CPU too slow for the real size; then the camera parts' saved bytes
   (image encoder, view transform) are extrapolated linearly in pixel count to 256 x 704, the
   rest is kept as measured, and the output says so. The measured RSS is not extrapolated. The
   extrapolation overestimates: at scale 0.5 it gave 4.46 GB for the camera parts against 3.71 GB
   measured at the real size, because the view transform's BEV-sized tensors do not grow with
   the image. The real size takes under a minute per fusion at 1 thread, so it is the default.

Writes ``benchmarks/results/memory.json`` (``--quick``: ``memory.quick.json``; or ``--out``).
The 2-core development machine is shared: memory figures do not depend on the load, the
recorded seconds do; each run records the load average around it.
"""

from __future__ import annotations

import argparse
import ctypes
import gc
import json
import multiprocessing
import os
import resource
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import RESULTS, ROOT, finish_context, machine, proc_kib, run_context, write_json  # noqa: E402

OUT = RESULTS / "memory.json"
PRESETS = ("demo", "bench")
TRAIN_FUSIONS = ("concat", "contrastalign", "graphbev", "lidar_only")
NUSCENES_FUSIONS = ("concat", "instances_only", "contrastalign")
# The budget for the demo training (issue 9): 4 GB, read as 4e9 bytes (the stricter reading).
TARGET_BYTES = 4e9
GB = 1e9
# The nuScenes preset's image size (conf/preset/nuscenes.yaml), the reference of the extrapolation.
NUSCENES_IMAGE = (256, 704)
# Swin-T's total stride: a smaller image must stay a multiple of it.
IMAGE_MULTIPLE = 32
CAMERA_PARTS = ("image_encoder", "view_transform")
PARTS = ("image_encoder", "view_transform", "lidar_encoder", "fusion", "head", "losses")
CHILD_TIMEOUT_S = 1200


# ----------------------------------------------------------------------------- /proc readers
def status_kib(field: str, pid: int | str = "self") -> int | None:
    """A ``/proc/<pid>/status`` field in KiB (``VmRSS``, ``VmHWM``), or None where it is missing."""
    return proc_kib("status", field, pid)


def pss_kib(pid: int | str = "self") -> int | None:
    """Proportional set size of a process in KiB (``/proc/<pid>/smaps_rollup``), or None."""
    return proc_kib("smaps_rollup", "Pss", pid)


def child_pids() -> list[int]:
    """Direct children of this process (the data-loader workers)."""
    pids: list[int] = []
    for task in Path("/proc/self/task").glob("*"):
        try:
            pids += [int(p) for p in (task / "children").read_text().split()]
        except (OSError, ValueError):
            continue
    return pids


def maxrss_bytes(who: int) -> int:
    """``getrusage(who).ru_maxrss`` in bytes (Linux reports KiB, macOS bytes)."""
    v = resource.getrusage(who).ru_maxrss
    return int(v if sys.platform == "darwin" else v * 1024)


def reset_peak_rss() -> bool:
    """Reset the kernel's peak-RSS counter of this process (``VmHWM``, which ``ru_maxrss``
    reads) to the current RSS; False where the kernel does not allow it."""
    try:
        with open("/proc/self/clear_refs", "w", encoding="ascii") as f:
            f.write("5")
        return True
    except OSError:
        return False


def trim_heap() -> None:
    """Hand freed heap memory back to the OS, so that an RSS increase measured next counts new
    allocations rather than reuse of what an earlier stage freed (glibc only)."""
    gc.collect()
    try:
        ctypes.CDLL("libc.so.6").malloc_trim(0)
    except (OSError, AttributeError):
        pass


# ----------------------------------------------------------------------------- training RSS (child)
def _train_hook_class():
    from contrastalign.engine.hooks import Hook

    class MemorySampler(Hook):
        """After every step: this process's VmRSS, and the PSS of it plus its workers."""

        def __init__(self):
            self.peak_rss_kib = 0
            self.peak_pss_total_kib = 0
            self.peak_pss_main_kib = 0
            self.max_workers_seen = 0
            self.pss_available = True

        def after_step(self) -> None:
            self.peak_rss_kib = max(self.peak_rss_kib, status_kib("VmRSS") or 0)
            main = pss_kib()
            if main is None:
                self.pss_available = False
                return
            workers = child_pids()
            self.max_workers_seen = max(self.max_workers_seen, len(workers))
            total = main + sum(pss_kib(p) or 0 for p in workers)
            self.peak_pss_main_kib = max(self.peak_pss_main_kib, main)
            self.peak_pss_total_kib = max(self.peak_pss_total_kib, total)

    return MemorySampler


def train_child(spec: dict) -> dict:
    """Train ``spec["steps"]`` steps of ``spec["preset"]`` x ``spec["fusion"]``; peak RSS figures."""
    from train_throughput import build

    from contrastalign.config.compose import compose_config
    from contrastalign.engine.hooks import LoggingHook, ProgressHook
    from contrastalign.engine.run import autocast_dtype
    from contrastalign.engine.trainer import Trainer

    import_rss = (status_kib("VmRSS") or 0) * 1024
    overrides = [f"preset={spec['preset']}", f"fusion={spec['fusion']}", "trainer.threads=1"]
    cache = None
    if compose_config(overrides).data.get("cache_dir"):
        # A fresh cache, as train_throughput.py uses: the workers render and write the samples
        # (the first epoch of a new bench run), and the shared cache of a running sweep is left alone.
        cache = Path(tempfile.mkdtemp(prefix=f"memory-{spec['preset']}-"))
        overrides.append(f"data.cache_dir={cache}")
    try:
        cfg = compose_config(overrides)
        dataset, model, optimizer, scheduler, sampler, kw = build(cfg)
        sampler_hook = _train_hook_class()()
        trainer = Trainer(
            model,
            optimizer,
            scheduler,
            dataset,
            sampler,
            kw,
            max_steps=int(spec["steps"]),
            grad_clip=float(cfg.trainer.grad_clip),
            autocast_dtype=autocast_dtype(str(cfg.trainer.autocast)),
            hooks=[LoggingHook(int(cfg.trainer.log_every)), ProgressHook(disable=True), sampler_hook],
        )
        t0 = time.perf_counter()
        trainer.train()
        seconds = time.perf_counter() - t0
        steps, loss = trainer.step, trainer.last_losses.get("loss")
        del trainer
        gc.collect()
        # Joins any worker that has exited but not been waited for: RUSAGE_CHILDREN only counts
        # children that were waited for.
        multiprocessing.active_children()
        live = child_pids()
    finally:
        if cache is not None:
            shutil.rmtree(cache, ignore_errors=True)
    workers = int(cfg.trainer.num_workers)
    main = maxrss_bytes(resource.RUSAGE_SELF)
    worker = maxrss_bytes(resource.RUSAGE_CHILDREN)
    return {
        "preset": spec["preset"],
        "fusion": spec["fusion"],
        "steps": steps,
        "batch_size": int(cfg.trainer.batch_size),
        "num_workers": workers,
        "cache": "fresh temporary cache" if cache is not None else "none",
        "params_M": sum(p.numel() for p in model.parameters()) / 1e6,
        "import_rss_bytes": import_rss,
        "main_peak_rss_bytes": main,
        "worker_peak_rss_bytes": worker,
        "upper_bound_bytes": main + workers * worker,
        "sampled_peak_rss_main_bytes": sampler_hook.peak_rss_kib * 1024,
        "sampled_peak_pss_main_bytes": sampler_hook.peak_pss_main_kib * 1024
        if sampler_hook.pss_available
        else None,
        "sampled_peak_pss_total_bytes": sampler_hook.peak_pss_total_kib * 1024
        if sampler_hook.pss_available
        else None,
        "max_workers_seen": sampler_hook.max_workers_seen,
        "workers_not_joined": len(live),
        "train_seconds": seconds,
        "last_loss": loss,
    }


# ----------------------------------------------------------------------------- saved tensors
def _storage_parts(t: torch.Tensor) -> list[tuple[tuple, int]]:
    """(key, bytes) of each storage behind ``t``: one for a strided tensor, one per component
    for a sparse one."""
    if t.layout == torch.strided:
        s = t.untyped_storage()
        return [((str(t.device), s.data_ptr()), s.nbytes())]
    if t.layout == torch.sparse_coo:
        parts = [t._indices(), t._values()]
    elif t.layout in (torch.sparse_csr, torch.sparse_bsr):
        parts = [t.crow_indices(), t.col_indices(), t.values()]
    elif t.layout in (torch.sparse_csc, torch.sparse_bsc):
        parts = [t.ccol_indices(), t.row_indices(), t.values()]
    else:  # an unknown layout: its nominal size, counted every time it is saved
        return [((str(t.device), "id", id(t)), t.numel() * t.element_size())]
    return [kv for p in parts for kv in _storage_parts(p)]


class SavedTensorCounter:
    """Counts the bytes autograd saves for backward while active, by detector part.

    Inside ``with counter:`` every tensor an autograd node saves goes through a pack hook that
    records its storage (once per ``data_ptr``: views share one) and the part whose forward is
    running (a stack kept by forward pre/post hooks on the model's direct children; ``losses``
    outside them). Parameters are left out (they are counted as parameters). The hooks return
    the tensor itself, so the measured forward keeps its memory behaviour. Not seen: tensors a
    custom ``autograd.Function`` keeps as plain ``ctx`` attributes instead of
    ``save_for_backward`` (the fused splat's cached pooling plan), and workspace freed within
    the forward.
    """

    def __init__(self, model: torch.nn.Module, top: int = 8):
        self.model = model
        self.param_keys = {k for p in model.parameters() for k, _ in _storage_parts(p.detach())}
        self.seen: dict[tuple, tuple[int, str]] = {}
        self.by_part: dict[str, int] = {p: 0 for p in PARTS}
        self.count = 0
        self.top = int(top)
        self.largest: list[dict] = []
        self._stack: list[str] = []
        self._handles: list = []
        self._hooks = None

    def _pack(self, t: torch.Tensor) -> torch.Tensor:
        part = self._stack[-1] if self._stack else "losses"
        new = 0
        for key, nbytes in _storage_parts(t):
            if key in self.param_keys or key in self.seen or nbytes == 0:
                continue
            self.seen[key] = (nbytes, part)
            new += nbytes
        if new:
            self.count += 1
            self.by_part[part] = self.by_part.get(part, 0) + new
            self.largest.append({"bytes": new, "shape": list(t.shape), "dtype": str(t.dtype), "part": part})
            self.largest = sorted(self.largest, key=lambda r: -r["bytes"])[: self.top]
        return t

    @staticmethod
    def _unpack(t: torch.Tensor) -> torch.Tensor:
        return t

    def _enter_part(self, name: str):
        def hook(module, args) -> None:
            self._stack.append(name)

        return hook

    def _leave_part(self, module, args, output) -> None:
        # Returns None: a forward hook's non-None return value would replace the module's output.
        self._stack.pop()

    @property
    def total(self) -> int:
        return sum(self.by_part.values())

    def __enter__(self) -> SavedTensorCounter:
        for name, child in self.model.named_children():
            if child is None:
                continue
            self._handles.append(child.register_forward_pre_hook(self._enter_part(name)))
            self._handles.append(child.register_forward_hook(self._leave_part))
        self._hooks = torch.autograd.graph.saved_tensors_hooks(self._pack, self._unpack)
        self._hooks.__enter__()
        return self

    def __exit__(self, *exc) -> None:
        self._hooks.__exit__(*exc)
        for h in self._handles:
            h.remove()
        self._handles.clear()


# ----------------------------------------------------------------------------- nuScenes (child)
def scaled_image(scale: float) -> tuple[int, int]:
    """The nuScenes image size times ``scale``, each side rounded to a multiple of 32 (>= 32)."""
    return tuple(
        max(IMAGE_MULTIPLE, round(s * scale / IMAGE_MULTIPLE) * IMAGE_MULTIPLE) for s in NUSCENES_IMAGE
    )


def nuscenes_child(spec: dict) -> dict:
    """One training step of ``preset=nuscenes`` x ``spec["fusion"]`` on batch 1: saved-tensor
    bytes by part, model-state bytes, and the peak memory increase of each stage."""
    from contrastalign.config.compose import compose_config
    from contrastalign.data.collate import collate
    from contrastalign.data.dataset import build_dataset
    from contrastalign.engine.optim import build_optimizer
    from contrastalign.engine.run import seed_everything
    from contrastalign.models.detector import build_detector

    device = torch.device(spec["device"])
    h, w = scaled_image(float(spec["scale"]))
    overrides = ["preset=nuscenes", f"fusion={spec['fusion']}", "trainer.batch_size=1"]
    overrides += [f"image.height={h}", f"image.width={w}"]
    if spec.get("root"):
        overrides += ["data=nuscenes", f"data.root={spec['root']}"]
    cfg = compose_config(overrides)
    seed_everything(int(cfg.seed))
    batch = collate([build_dataset(cfg, "train")[0]]).to(device)
    torch.manual_seed(0)
    model = build_detector(cfg).to(device).train()
    optimizer = build_optimizer(model, float(cfg.trainer.lr), float(cfg.trainer.weight_decay))
    trainable = [p for p in model.parameters() if p.requires_grad]
    param_bytes = sum(p.numel() * p.element_size() for p in model.parameters())
    grad_bytes = sum(p.numel() * p.element_size() for p in trainable)
    buffer_bytes = sum(b.numel() * b.element_size() for b in model.buffers())

    stages: dict[str, float] = {}
    peaks: dict[str, int] = {}
    if device.type == "cuda":
        torch.cuda.synchronize(device)
        torch.cuda.reset_peak_memory_stats(device)
        base = torch.cuda.memory_allocated(device)

        def peak() -> int:
            torch.cuda.synchronize(device)
            return torch.cuda.max_memory_allocated(device) - base

        method = "torch.cuda.max_memory_allocated - memory_allocated before the forward"
    else:
        trim_heap()
        reset_ok = reset_peak_rss()
        base = (status_kib("VmRSS") or 0) * 1024

        def peak() -> int:
            return maxrss_bytes(resource.RUSAGE_SELF) - base

        method = (
            "peak RSS (ru_maxrss, reset via /proc/self/clear_refs) - RSS before the forward"
            if reset_ok
            else "ru_maxrss - RSS before the forward (peak counter not resettable: valid only where it exceeds earlier peaks)"
        )
    t0 = time.perf_counter()
    with SavedTensorCounter(model) as counter:
        losses = model(batch)
        total = sum(losses.values())
    peaks["forward"] = peak()
    stages["forward_s"] = time.perf_counter() - t0
    if not torch.isfinite(total):
        raise FloatingPointError(
            f"nuScenes {spec['fusion']}: the training loss is not finite ({float(total)})"
        )
    t0 = time.perf_counter()
    total.backward()
    peaks["forward_backward"] = peak()
    stages["backward_s"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    torch.nn.utils.clip_grad_norm_(model.parameters(), float(cfg.trainer.grad_clip))
    optimizer.step()
    peaks["step"] = peak()
    stages["step_s"] = time.perf_counter() - t0
    adam_bytes = sum(
        v.numel() * v.element_size()
        for s in optimizer.state.values()
        for k, v in s.items()
        if k in ("exp_avg", "exp_avg_sq") and torch.is_tensor(v)
    )

    measured_pixels, ref_pixels = h * w, NUSCENES_IMAGE[0] * NUSCENES_IMAGE[1]
    factor = ref_pixels / measured_pixels
    camera = sum(counter.by_part[p] for p in CAMERA_PARTS)
    saved_ref = counter.total - camera + camera * factor
    state = param_bytes + grad_bytes + 2 * param_bytes + buffer_bytes
    return {
        "fusion": spec["fusion"],
        "device": str(device),
        "image": [h, w],
        "data": f"nuscenes at {spec['root']}" if spec.get("root") else "synthetic world",
        "points": int(batch.points_mask.sum()),
        "gt_boxes": int(batch.gt_boxes[0].shape[0]),
        "params_M": param_bytes / 4e6,
        "saved_bytes": counter.total,
        "saved_by_part_bytes": dict(counter.by_part),
        "saved_tensors": counter.count,
        "largest_saved": counter.largest,
        "param_bytes": param_bytes,
        "grad_bytes": grad_bytes,
        "adamw_bytes_2x_params": 2 * param_bytes,
        "adamw_bytes_allocated": adam_bytes,
        "buffer_bytes": buffer_bytes,
        "estimate_bytes": counter.total + state,
        "extrapolated": factor != 1.0,
        "pixel_factor": factor,
        "saved_bytes_at_256x704": saved_ref,
        "estimate_bytes_at_256x704": saved_ref + state,
        "peak_increase_bytes": peaks,
        "peak_method": method,
        "losses": {k: float(v.detach()) for k, v in losses.items()},
        **stages,
    }


# ----------------------------------------------------------------------------- parent
def run_child(kind: str, spec: dict) -> dict:
    """Run one measurement in a fresh interpreter; its result, or ``{"error": ...}``."""
    with tempfile.TemporaryDirectory(prefix="contrastalign-memory-") as d:
        out = Path(d) / "result.json"
        cmd = [sys.executable, str(Path(__file__).resolve()), "--child", kind, "--spec", json.dumps(spec)]
        cmd += ["--child-out", str(out)]
        # One thread in the child and in whatever it forks (BLAS/OpenMP read these at start-up).
        env = {**os.environ, "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}
        ctx = run_context(1)
        ru0 = resource.getrusage(resource.RUSAGE_CHILDREN)
        try:
            proc = subprocess.run(
                cmd, cwd=ROOT, env=env, capture_output=True, text=True, timeout=CHILD_TIMEOUT_S
            )
            rc, tail = proc.returncode, (proc.stdout + proc.stderr).strip().splitlines()[-12:]
        except subprocess.TimeoutExpired:
            rc, tail = -1, [f"timed out after {CHILD_TIMEOUT_S} s"]
        ru1 = resource.getrusage(resource.RUSAGE_CHILDREN)
        ctx = finish_context(ctx)
        # finish_context's cpu_over_wall reads this (waiting) process's CPU time; the work ran in
        # the child and its workers, whose CPU time RUSAGE_CHILDREN has once they are waited for.
        cpu = (ru1.ru_utime - ru0.ru_utime) + (ru1.ru_stime - ru0.ru_stime)
        ctx["cpu_over_wall"] = round(cpu / max(ctx["seconds"], 1e-9), 3)
        ctx["cpu_over_wall_of"] = "the child and its data workers"
        if rc != 0 or not out.is_file():
            return {"error": f"child exited with {rc}: " + " | ".join(tail[-4:]), "context": ctx}
        res = json.loads(out.read_text())
    res["context"] = ctx
    return res


def gb(x: float | None) -> str:
    return "    -" if x is None else f"{x / GB:5.2f}"


def print_train_table(runs: dict, steps: int) -> list[str]:
    lines = [
        f"Peak RSS of training (fresh subprocess per run, {steps} optimiser steps, 1 torch thread, the preset's "
        "data workers; GB = 1e9 bytes; target <= 4 GB for the demo)",
        f"{'preset':7s}{'fusion':15s}{'workers':>8s}{'import':>8s}{'main':>8s}{'worker':>8s}"
        f"{'main+w':>8s}{'PSS':>8s}{'/ 4 GB':>8s}  ok",
    ]
    for key, r in runs.items():
        if "error" in r:
            lines.append(f"{key:22s} error: {r['error']}")
            continue
        ratio = r["upper_bound_bytes"] / TARGET_BYTES
        lines.append(
            f"{r['preset']:7s}{r['fusion']:15s}{r['num_workers']:8d}{gb(r['import_rss_bytes']):>8s}"
            f"{gb(r['main_peak_rss_bytes']):>8s}{gb(r['worker_peak_rss_bytes']):>8s}{gb(r['upper_bound_bytes']):>8s}"
            f"{gb(r['sampled_peak_pss_total_bytes']):>8s}{ratio:8.2f}  {'yes' if ratio <= 1 else 'NO'}"
        )
    lines.append(
        "main = ru_maxrss(SELF); worker = ru_maxrss(CHILDREN) (the largest worker); main+w = main + workers x "
        "worker, an upper bound (copy-on-write pages count twice); PSS = max sampled at step ends of the "
        "proportional set size of main + workers (what the machine held); import = RSS after imports."
    )
    return lines


def print_nuscenes_table(runs: dict) -> list[str]:
    done = {k: r for k, r in runs.items() if "error" not in r}
    any_r = next(iter(done.values()), None)
    cuda = any_r is not None and any_r["device"].startswith("cuda")
    head = "CUDA max_memory_allocated increase" if cuda else "peak RSS increase"
    tag = "CUDA" if cuda else "RSS"
    lines = []
    if any_r is not None:
        h, w = any_r["image"]
        size = (
            f"{h} x {w} images, the real size"
            if not any_r["extrapolated"]
            else f"measured at {h} x {w} images; the camera parts' saved bytes extrapolated linearly in "
            f"pixel count (x{any_r['pixel_factor']:.2f}) to 256 x 704; the rest and the {head} as measured"
        )
        lines.append(
            f"Training memory at preset=nuscenes, batch 1 ({size}; {any_r['data']}, "
            f"{any_r['points']} points, {any_r['gt_boxes']} GT boxes; {any_r['device']}, 1 thread; GB = 1e9 bytes)"
        )
    lines.append(
        f"{'fusion':15s}{'saved':>7s}{'params':>7s}{'grads':>7s}{'AdamW':>7s}{'buffer':>7s}{'estim.':>7s}"
        f"  |{tag + ' fwd':>9s}{'+bwd':>6s}{'+step':>6s}  |{'fwd s':>6s}{'bwd s':>6s}"
    )
    for key, r in runs.items():
        if "error" in r:
            lines.append(f"{key:15s} error: {r['error']}")
            continue
        p = r["peak_increase_bytes"]
        lines.append(
            f"{r['fusion']:15s}{gb(r['saved_bytes_at_256x704']):>7s}{gb(r['param_bytes']):>7s}"
            f"{gb(r['grad_bytes']):>7s}{gb(r['adamw_bytes_2x_params']):>7s}{gb(r['buffer_bytes']):>7s}"
            f"{gb(r['estimate_bytes_at_256x704']):>7s}  |{gb(p['forward']):>9s}"
            f"{gb(p['forward_backward']):>6s}{gb(p['step']):>6s}  |{r['forward_s']:6.1f}{r['backward_s']:6.1f}"
        )
    extrapolated = any_r is not None and any_r["extrapolated"]
    lines.append("saved activations by part (GB" + (", camera parts extrapolated)" if extrapolated else ")"))
    lines.append(f"{'fusion':15s}" + "".join(f"{p:>15s}" for p in PARTS) + f"{'tensors':>9s}")
    for key, r in done.items():
        by = dict(r["saved_by_part_bytes"])
        for p in CAMERA_PARTS:
            by[p] = by[p] * r["pixel_factor"]
        lines.append(f"{key:15s}" + "".join(f"{gb(by[p]):>15s}" for p in PARTS) + f"{r['saved_tensors']:9d}")
    lines.append(
        "saved = bytes autograd saves for backward during the forward (one count per storage, parameters "
        "excluded); AdamW = 2 x params; estim. = saved + params + grads + AdamW + buffers; "
        f"{tag} fwd / +bwd / +step = the {head} over the memory before the forward, after the forward, the "
        "backward and the optimiser step (which allocates the AdamW moments)."
    )
    return lines


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--parts", default="train,nuscenes", help="comma list of: train, nuscenes")
    ap.add_argument("--presets", default=",".join(PRESETS), help=f"comma list of {PRESETS}")
    ap.add_argument("--fusions", default=",".join(TRAIN_FUSIONS), help="fusions for the training RSS")
    ap.add_argument("--steps", type=int, default=20, help="optimiser steps per training run")
    ap.add_argument("--nuscenes-fusions", default=",".join(NUSCENES_FUSIONS))
    ap.add_argument(
        "--nuscenes-scale", type=float, default=1.0, help="image side scale for the nuScenes preset (<= 1)"
    )
    ap.add_argument("--nuscenes-root", default=None, help="a raw-layout nuScenes folder (default: synthetic)")
    ap.add_argument("--device", default="cpu", help="cpu | cuda (the nuScenes part; training RSS is on CPU)")
    ap.add_argument(
        "--quick",
        action="store_true",
        help="demo/concat 3 steps, nuScenes concat at scale 0.5: a smoke run",
    )
    ap.add_argument("--out", type=Path, default=None)
    ap.add_argument("--child", choices=("train", "nuscenes"), help=argparse.SUPPRESS)
    ap.add_argument("--spec", default="{}", help=argparse.SUPPRESS)
    ap.add_argument("--child-out", type=Path, default=None, help=argparse.SUPPRESS)
    args = ap.parse_args()

    if args.child:
        torch.set_num_threads(1)
        res = (train_child if args.child == "train" else nuscenes_child)(json.loads(args.spec))
        args.child_out.write_text(json.dumps(res, indent=2) + "\n")
        return

    if args.quick:
        args.presets, args.fusions, args.steps = "demo", "concat", 3
        args.nuscenes_fusions, args.nuscenes_scale = "concat", 0.5
    parts = [p for p in args.parts.split(",") if p]
    if set(parts) - {"train", "nuscenes"}:
        raise SystemExit(
            f"--parts: unknown {sorted(set(parts) - {'train', 'nuscenes'})}; choose train, nuscenes"
        )
    presets = [p for p in args.presets.split(",") if p]
    if set(presets) - set(PRESETS):
        raise SystemExit(f"--presets: unknown {sorted(set(presets) - set(PRESETS))}; choose from {PRESETS}")
    if not 0 < args.nuscenes_scale <= 1:
        raise SystemExit(f"--nuscenes-scale must be in (0, 1], got {args.nuscenes_scale}")
    if args.steps < 1:
        raise SystemExit(f"--steps must be >= 1, got {args.steps}")
    if args.device.startswith("cuda") and not torch.cuda.is_available():
        raise SystemExit(
            "--device cuda: no CUDA device is visible to torch; run on a GPU machine or use --device cpu"
        )
    if args.nuscenes_root and not (Path(args.nuscenes_root).is_dir()):
        raise SystemExit(
            f"--nuscenes-root {args.nuscenes_root} is not a folder; give a raw-layout nuScenes root"
        )
    out_path = args.out or (OUT.with_suffix(".quick.json") if args.quick else OUT)

    result: dict = {
        "what": "peak memory of training: RSS at demo/bench (fresh subprocess per run), saved activations "
        "+ model state at the nuScenes preset (batch 1)",
        **machine(torch.device(args.device if "nuscenes" in parts else "cpu")),
        "note": "shared 2-core CPU: memory does not depend on the load, the recorded seconds do",
        "target_bytes": TARGET_BYTES,
        "steps": args.steps,
        "train": {},
        "nuscenes": {},
    }
    printed: list[str] = []
    if "train" in parts:
        for preset in presets:
            for fusion in [f for f in args.fusions.split(",") if f]:
                key = f"{preset}/{fusion}"
                print(f"[train {key}] {args.steps} steps ...", flush=True)
                r = run_child("train", {"preset": preset, "fusion": fusion, "steps": args.steps})
                result["train"][key] = r
                print(
                    f"  {r['error']}"
                    if "error" in r
                    else f"  main {gb(r['main_peak_rss_bytes'])} GB, worker {gb(r['worker_peak_rss_bytes'])} GB, "
                    f"PSS {gb(r['sampled_peak_pss_total_bytes'])} GB ({r['context']['seconds']:.0f} s)",
                    flush=True,
                )
                write_json(out_path, result)
        printed += print_train_table(result["train"], args.steps) + [""]
    if "nuscenes" in parts:
        for fusion in [f for f in args.nuscenes_fusions.split(",") if f]:
            print(f"[nuscenes {fusion}] scale {args.nuscenes_scale} on {args.device} ...", flush=True)
            spec = {
                "fusion": fusion,
                "scale": args.nuscenes_scale,
                "device": args.device,
                "root": args.nuscenes_root,
            }
            r = run_child("nuscenes", spec)
            result["nuscenes"][fusion] = r
            print(
                f"  {r['error']}"
                if "error" in r
                else f"  saved {gb(r['saved_bytes'])} GB, estimate {gb(r['estimate_bytes_at_256x704'])} GB "
                f"({r['context']['seconds']:.0f} s)",
                flush=True,
            )
            write_json(out_path, result)
        printed += print_nuscenes_table(result["nuscenes"])
    result["table"] = printed
    write_json(out_path, result)
    print("\n" + "\n".join(printed))
    print(f"wrote {out_path}  (load average now {os.getloadavg()[0]:.2f})")


if __name__ == "__main__":
    main()
