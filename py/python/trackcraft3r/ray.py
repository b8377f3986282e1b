"""The batch pipeline on a Ray cluster: ``pip install 'trackcraft3r[ray]'``.

:func:`run` reads the same inputs as ``trackcraft3r batch`` (a folder of clips or a JSON
Lines manifest), makes a Ray Data dataset of the jobs and maps it with :class:`TrackActor`,
a stateful actor class that loads the tracker once per actor (one actor per GPU by
default, ``num_gpus=1``; CPU actors with ``gpus_per_actor=0``). Each actor reads its clip on
its worker, tracks it and commits its outputs to the shared output folder exactly as
``batch`` does (:func:`trackcraft3r.run_job`: a temporary folder renamed into place,
``done.json`` last), and returns a small record (status, seconds, and with ``score=`` the
metrics of a clip that carries ground truth). The driver gathers the records and writes
``summary.json`` (with the metrics averaged over the clips: an ``eval`` run on the cluster)
and ``failures.jsonl``.

Resume and failure isolation are ``batch``'s: a clip already done is skipped, a clip that
fails is a record with its error. A worker that dies mid-clip leaves only a hidden temporary
folder; Ray restarts the actor and retries the clip, and what is still missing after that is
done by the next run. Vulkan ignores ``CUDA_VISIBLE_DEVICES``, so an actor maps the GPU Ray
assigned it to a Vulkan adapter by PCI bus id (:func:`assigned_adapter`). See docs/ray.md.
"""

import json
import os
import socket
import subprocess
import time

import numpy as np

import trackcraft3r

WORKERS_DIR = ".workers"


def _ray():
    try:
        import ray
        import ray.data  # noqa: F401
    except ImportError as e:  # pragma: no cover - exercised where Ray is absent
        raise ImportError(
            "trackcraft3r.ray needs Ray Data; install it with: pip install 'trackcraft3r[ray]'"
        ) from e
    return ray


def nvidia_smi_table():
    """The text of ``nvidia-smi --query-gpu=index,uuid,pci.bus_id --format=csv,noheader``,
    or None where nvidia-smi is missing or fails."""
    try:
        return subprocess.run(
            ["nvidia-smi", "--query-gpu=index,uuid,pci.bus_id", "--format=csv,noheader"],
            capture_output=True,
            text=True,
            timeout=30,
            check=True,
        ).stdout
    except (OSError, subprocess.SubprocessError):
        return None


def assigned_adapter(gpu_ids=None, nvidia_smi=None, adapters=None):
    """The Vulkan adapter index of the GPU Ray assigned this worker (its first one), or None
    on a worker without a GPU. ``gpu_ids`` defaults to ``ray.get_gpu_ids()`` (physical ids),
    ``nvidia_smi`` to :func:`nvidia_smi_table`'s output, ``adapters`` to this machine's."""
    if gpu_ids is None:
        gpu_ids = _ray().get_gpu_ids()
    if not gpu_ids:
        return None
    if nvidia_smi is None:
        nvidia_smi = nvidia_smi_table()
    return trackcraft3r.adapter_for_gpu(str(gpu_ids[0]), nvidia_smi, adapters)


class TrackActor:
    """One tracker per actor; ``__call__`` tracks a batch of jobs (``{"job": [line, ...]}``)
    and returns ``{"record": [json, ...]}``.

    While it works, the actor keeps ``<output>/.workers/<host>-<pid>.json`` saying which
    clip it is on (``{"host", "pid", "clip", "since"}``; ``clip`` is null between clips), so
    an operator can see who does what and which process to look at.
    """

    def __init__(self, model, output, settings, device="gpu", adapter=None, geometry=None):
        if device == "gpu" and adapter is None:
            adapter = assigned_adapter()
        self.tracker = trackcraft3r.load(**model, device=device, adapter=adapter)
        # DA3 for the clips without depth and cameras, on the same actor and device.
        self.geometry = None
        if geometry is not None:
            self.geometry = trackcraft3r.load_geometry(**geometry, device=device, adapter=adapter)
        self.output = output
        self.settings = settings
        workers = os.path.join(output, WORKERS_DIR)
        os.makedirs(workers, exist_ok=True)
        self.beat = os.path.join(workers, f"{socket.gethostname()}-{os.getpid()}.json")
        self._heartbeat(None)

    def _heartbeat(self, clip):
        tmp = f"{self.beat}.tmp"
        with open(tmp, "w") as f:
            json.dump({"host": socket.gethostname(), "pid": os.getpid(), "clip": clip, "since": time.time()}, f)
        os.replace(tmp, self.beat)

    def __call__(self, batch):
        records = []
        for job in batch["job"]:
            job = str(job)
            self._heartbeat(json.loads(job).get("name"))
            r = trackcraft3r.run_job(self.tracker, job, self.output, geometry=self.geometry, **self.settings)
            records.append(json.dumps(r))
        self._heartbeat(None)
        return {"record": np.array(records, dtype=object)}


def run(
    input,
    output,
    *,
    base,
    checkpoint,
    null_context,
    config=None,
    device="gpu",
    actors=1,
    gpus_per_actor=None,
    cpus_per_actor=1,
    defaults=None,
    force=False,
    preview=False,
    tapip3d=False,
    exr=False,
    ply=None,
    csv_grid=None,
    grid=None,
    score=None,
    align="sim3",
    seed=0,
    da3=None,
    process_res=504,
):
    """Track every clip of ``input`` on the Ray cluster (``ray.init()`` is called when Ray
    is not initialized: ``RAY_ADDRESS`` or a local cluster).

    Args:
        input: a folder of clips or a JSON Lines manifest, at a path every worker sees.
        output: the shared output folder (every worker writes its clips there).
        base, checkpoint, null_context, config: the model files, at paths every worker sees.
        device: ``"gpu"`` (wgpu: a GPU, or lavapipe on a machine without one) or ``"cpu"``.
        actors: number of actors (for GPUs: the number of GPUs to use).
        gpus_per_actor: Ray GPUs per actor (default 1 with ``device="gpu"``, else 0; 0 with
            ``device="gpu"`` runs on whatever adapter the worker picks, e.g. lavapipe; 0.5
            puts two actors on each GPU).
        cpus_per_actor: Ray CPUs per actor.
        defaults, force, preview, tapip3d, exr, ply, csv_grid, grid: as for
            :func:`trackcraft3r.run_job` / ``trackcraft3r batch``.
        score, align, seed: score the clips that carry ground truth (``"official"`` or
            ``"tapvid3d"``, as ``trackcraft3r eval`` does); each record then has its
            ``metrics`` and the summary's ``mean_metrics`` averages them over the clips.
        da3, process_res: the Depth Anything 3 model (a folder or Hub reference, see
            :func:`trackcraft3r.load_geometry`) each actor loads beside its tracker for the
            videos and frame folders without depth and cameras; None: such clips fail.

    Returns:
        the summary (``done``, ``skipped``, ``failed``, ``seconds_per_clip``, ``failures``,
        ``mean_metrics``, ...) with the per-clip ``records``; also written to
        ``summary.json`` and ``failures.jsonl`` in ``output``.
    """
    ray = _ray()
    if not ray.is_initialized():
        ray.init()
    t0 = time.monotonic()
    output = os.path.abspath(os.fspath(output))
    os.makedirs(output, exist_ok=True)
    jobs = trackcraft3r.list_jobs(os.path.abspath(os.fspath(input)))
    if not jobs:
        raise ValueError(f"no clips in {input}")
    model = {"base": os.fspath(base), "checkpoint": os.fspath(checkpoint), "null_context": os.fspath(null_context)}
    if config is not None:
        model["config"] = os.fspath(config)
    settings = dict(
        defaults=defaults,
        force=force,
        preview=preview,
        tapip3d=tapip3d,
        exr=exr,
        ply=ply,
        csv_grid=csv_grid,
        grid=grid,
        model=f"{model['base']} + {model['checkpoint']}",
        score=score,
        align=align,
        seed=seed,
    )
    if gpus_per_actor is None:
        gpus_per_actor = 1 if device == "gpu" else 0
    ds = ray.data.from_items([{"job": j} for j in jobs], override_num_blocks=len(jobs))
    ds = ds.map_batches(
        TrackActor,
        batch_size=1,
        batch_format="numpy",
        compute=ray.data.ActorPoolStrategy(size=actors),
        fn_constructor_kwargs=dict(
            model=model,
            output=output,
            settings=settings,
            device=device,
            geometry=None if da3 is None else {"da3": os.fspath(da3), "process_res": process_res},
        ),
        num_gpus=gpus_per_actor,
        num_cpus=cpus_per_actor,
    )
    records = [json.loads(row["record"]) for row in ds.iter_rows()]
    summary = trackcraft3r.write_summary(output, records, time.monotonic() - t0)
    summary["records"] = records
    return summary
