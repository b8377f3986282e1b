"""Train the demo TrackCraft3R on procedural scenes (PyTorch, CPU or CUDA) as a resumable run
that spans as many stops as it needs. Stages, each a fixed number of steps with its own
warm-up + cosine schedule:

1. vae: the three autoencoders on random crops (RGB and residual fields, pointmaps,
   visibility); a share of the crops centred on moving pixels;
2. base: the full DiT on cached latents (its track-latent half against the encoded targets,
   each channel optionally divided by its std);
3. lora: LoRA (alpha = rank) on q,k,v,o of both attentions and ffn.0/2 with the base frozen,
   plus the patch embedding and head, on latents;
4. e2e: end to end on whole clips: LoRA, heads and all three VAEs through the decoders.

Loss (the paper's, plus weights): MSE on the residual in normalized pointmap space, target
normalized(gt_track) - normalized_0 with the clip's own mean/scale (SPEC 2), plus 0.1 x BCE on
visibility (decoder output averaged over channels, then sigmoid). The residual MSE weighs
moving pixels (1 + moving_weight) x and adds static_weight x the MSE over the static pixels
alone (a background term whose weight does not shrink as the moving share grows). The e2e
stage also keeps the residual autoencoder matched (ae_weight x its reconstruction loss on
ae_frames frames per clip): the DiT's residual latents were trained against its encoder.

The run folder (e.g. training/runs/<name>/, small enough to commit):
  state.safetensors  the complete state, rewritten atomically (temp file + rename) every
                     --save-min minutes, at each stage's end and when stopped (SIGINT/SIGTERM,
                     --stop-after-*): weights, AdamW moments, the recipe, the stage and step,
                     the data sampler's RNG state, torch's RNG states. 5D kernels whose unused
                     temporal slices are all zero are stored as their last slice.
  log.jsonl          one JSON object a line: "train" (stage, step, losses, lr, steps/s),
                     "eval" (held-out proxy metrics: evaluate.proxy_metrics on the model-selection
                     seeds), "resume" and "stage" events
  baseline.json      the same proxy metrics for the shipped model (crates/trackcraft3r/assets/demo)

Continuing from the state gives the same weights, bit for bit on the CPU, as a run that never
stopped (training/test_train.py); the state moves between CPU and CUDA (--device).

    python training/train.py --run training/runs/wide8 --new --vae-dim 8   # start (recipe options)
    nice -n 19 python training/train.py --run training/runs/wide8          # continue where it stopped
    python training/train.py --run training/runs/wide8 --device cuda        # the same, on a GPU
    python training/train.py --run training/runs/wide8 --export DIR         # released layout, for evaluate.py
    python training/train.py --run training/runs/wide8 --status             # stage, step, last metrics, steps/s
"""
import argparse
import datetime
import json
import math
import os
import signal
import sys
import time
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F
from safetensors.torch import load_file, save_file

import data
import evaluate
import model as M
import scene

ROOT = Path(__file__).resolve().parent.parent
SHIPPED = ROOT / "crates/trackcraft3r/assets/demo"
STAGES = ("vae", "base", "lora", "e2e")
FORMAT = 1  # state.safetensors layout version
DELTA_GAIN = 10.0  # the residual VAE sees 10 x the residual (it is small next to RGB)
LR = {"vae": 3e-3, "base": 1e-3, "lora": 5e-4, "e2e": 3e-4}
WEIGHT_DECAY = {"vae": 0.0, "base": 1e-4, "lora": 1e-4, "e2e": 0.0}
HEADS = ("patch_embedding.weight", "patch_embedding.bias", "head.head.weight", "head.head.bias", "head.modulation")


def config(vae_dim):
    return {
        "dit": {"dim": 96, "num_heads": 4, "ffn_dim": 256, "num_layers": 4, "text_dim": 32, "freq_dim": 32},
        "vae": {"dim": vae_dim, "z_dim": 16, "dim_mult": [1, 2, 4, 4], "num_res_blocks": 2,
                "temperal_downsample": [False, True, True]},
        "timestep": 4.96875,
        "diag_max_depth": 80.0,
        "percentile_lo": 2.0,
        "percentile_hi": 98.0,
        "resize_mode": "stretch",
        "height": scene.H,
        "width": scene.W,
        "interleave_stride": 0,
    }


def delta_gain(model_dir):
    """The DELTA_GAIN a saved model was trained with (train_summary.json; 10 before it was recorded)."""
    f = Path(model_dir) / "train_summary.json"
    return float(json.loads(f.read_text()).get("delta_gain", 10.0)) if f.exists() else 10.0


# ------------------------------------------------------------------ data
def batch(pool, idx, rng, dev):
    """Whole clips idx of the pool -> rgb, normed, target (B,T,3,H,W), vis (B,T,H,W); the
    batch is flipped horizontally with probability 1/2 (x of the points flips with it)."""
    items = [pool[int(i)] for i in idx]
    rgb = torch.from_numpy(np.stack([it["rgb"] for it in items])).float() * (2 / 255) - 1
    nrm = torch.from_numpy(np.stack([it["normed"] for it in items]))
    tgt = torch.from_numpy(np.stack([it["target"] for it in items]))
    vis = torch.from_numpy(np.stack([it["vis"] for it in items])).float()
    c = lambda x: x.permute(0, 1, 4, 2, 3).contiguous().to(dev)  # (B,T,H,W,3) -> (B,T,3,H,W)
    if rng.random() < 0.5:
        flip = torch.tensor([-1.0, 1.0, 1.0])
        rgb, nrm, tgt, vis = rgb.flip(3), nrm.flip(3) * flip, tgt.flip(3) * flip, vis.flip(3)
    return c(rgb), c(nrm), c(tgt), vis.to(dev)


def crops(pool, rng, n, dev, ch=32, cw=32, moving_frac=0.0):
    """Random crops; a share moving_frac of them centred on a moving pixel of a frame t >= 1
    (a uniform crop of a clip shows a moving object in only some of them)."""
    out = {"rgb": [], "normed": [], "target": [], "vis": []}
    for _ in range(n):
        it = pool[int(rng.integers(len(pool)))]
        f = rng.integers(it["rgb"].shape[0])
        y, x = rng.integers(0, scene.H - ch + 1), rng.integers(0, scene.W - cw + 1)
        if rng.random() < moving_frac:
            f = rng.integers(1, it["rgb"].shape[0])
            mv = np.argwhere(np.linalg.norm(it["target"][f], axis=-1) > data.MOVING_N)
            if len(mv):
                cy, cx = mv[rng.integers(len(mv))]
                y = int(np.clip(cy - ch // 2, 0, scene.H - ch))
                x = int(np.clip(cx - cw // 2, 0, scene.W - cw))
        for k in out:
            out[k].append(it[k][f, y:y + ch, x:x + cw])
    rgb = torch.from_numpy(np.stack(out["rgb"])).float().permute(0, 3, 1, 2) * (2 / 255) - 1
    nrm = torch.from_numpy(np.stack(out["normed"])).permute(0, 3, 1, 2)
    tgt = torch.from_numpy(np.stack(out["target"])).permute(0, 3, 1, 2)
    vis = torch.from_numpy(np.stack(out["vis"])).float()
    return [t.contiguous().to(dev) for t in (rgb, nrm, tgt, vis)]


def vis_image(vis):
    """Visibility (N,H,W) in {0,1} -> the 3-channel image the visibility VAE encodes."""
    return (vis * 2 - 1).unsqueeze(1).expand(-1, 3, -1, -1).contiguous() * 3.0


# ------------------------------------------------------------------ losses
def residual_loss(pred, tgt, mv, r):
    """The residual MSE (pred and tgt at DELTA_GAIN x; mv the moving mask, data.moving_mask):
    moving pixels weigh 1 + moving_weight, plus static_weight x the MSE over the static pixels
    alone (the background term)."""
    err = (pred - tgt).pow(2)
    w = 1 + r["moving_weight"] * mv
    loss = (err * w).mean() / w.mean()
    if r["static_weight"] > 0:
        st = (1 - mv).expand_as(err)
        loss = loss + r["static_weight"] * (err * st).sum() / st.sum().clamp_min(1.0)
    return loss


def lr_at(lr, step, total):
    """Linear warm-up over 20 steps, then cosine from lr to 5% of it over the stage."""
    return lr * min(1.0, (step + 1) / 20) * (0.05 + 0.95 * 0.5 * (1 + math.cos(math.pi * min(step / max(total, 1), 1.0))))


# ------------------------------------------------------------------ the run
class Stop(Exception):
    pass


def next_stage(recipe, stage=None):
    """The first stage after `stage` (from the start when None) with steps to do, else None."""
    start = 0 if stage is None else STAGES.index(stage) + 1
    return next((s for s in STAGES[start:] if recipe[s + "_steps"] > 0), None)


class Run:
    """A training run: the recipe, the model, the stage being trained and its optimizer and
    sampler, and the run folder they are saved to."""

    def __init__(self, folder, recipe, dev, ram_clips):
        self.folder, self.r, self.dev = Path(folder), recipe, dev
        self.cfg = config(recipe["vae_dim"])
        self.pool = data.ClipPool(recipe["data"], recipe["clips"], self.cfg, ram_clips)
        torch.manual_seed(recipe["seed"])
        self.net = M.TrackCraft3R(self.cfg)
        g = torch.Generator().manual_seed(recipe["seed"] + 1)
        self.net.null_context = torch.cat([torch.randn(1, self.cfg["dit"]["text_dim"], generator=g),
                                           torch.zeros(7, self.cfg["dit"]["text_dim"])])
        self.stage, self.step, self.steps_done = STAGES[0], 0, {s: 0 for s in STAGES}
        self.opt, self.rng, self.lat, self.std = None, None, None, None
        self.log_f = None

    # ---------------------------------------------------------- stage set-up
    def params(self, stage):
        """The trainable parameters of a stage, in a fixed order (the optimizer state's keys)."""
        net = self.net
        vaes = [(f"{n}.{k}", p) for n in ("vae", "vae_pj", "vae_vis") for k, p in getattr(net, n).p.items()]
        heads = [(f"dit.{k.replace('.', '__')}", net.dit.w(k)) for k in HEADS]
        lora = [(f"dit.lora.{k}", p) for k, p in net.dit.lora.items()]
        if stage == "vae":
            return vaes
        if stage == "base":
            return [(f"dit.{k}", p) for k, p in net.dit.p.items()]
        if stage == "lora":
            return lora + heads
        return lora + heads + vaes

    def enter(self, stage):
        """Set up `stage` at its step 0: trainable flags, LoRA, optimizer, sampler (the latent
        cache of the DiT stages is built at their first step)."""
        net = self.net
        if stage in ("lora", "e2e") and not len(net.dit.lora):
            net.dit.add_lora(self.r["lora_rank"], seed=self.r["seed"])
            net.dit.lora.to(self.dev)
        net.requires_grad_(False)
        named = self.params(stage)
        for _, p in named:
            p.requires_grad_(True)
        self.opt = torch.optim.AdamW([p for _, p in named], lr=LR[stage], weight_decay=WEIGHT_DECAY[stage])
        self.rng = np.random.default_rng([self.r["seed"], STAGES.index(stage)])
        self.stage, self.step = stage, 0
        self.lat = None

    @torch.no_grad()
    def cache_latents(self):
        """Per clip of the pool's first latent_clips: geometry latents (32,T,h,w) and target
        track latents (32,T,h,w) through the (frozen, in these stages) encoders; recomputed on
        every start, so the state needs none of them."""
        t = time.time()
        net, out = self.net, []
        for i in range(min(self.r["latent_clips"], len(self.pool))):
            it = self.pool[i]
            rgb = torch.from_numpy(it["rgb"]).float().permute(0, 3, 1, 2).to(self.dev) * (2 / 255) - 1
            nrm = torch.from_numpy(it["normed"]).permute(0, 3, 1, 2).contiguous().to(self.dev)
            tgt = torch.from_numpy(it["target"]).permute(0, 3, 1, 2).contiguous().to(self.dev)
            vis = torch.from_numpy(it["vis"]).float().to(self.dev)
            geo = torch.cat([net.vae.encode(rgb), net.vae_pj.encode(nrm)], 1).permute(1, 0, 2, 3)
            trk = torch.cat([net.vae.encode(tgt * DELTA_GAIN), net.vae_vis.encode(vis_image(vis))], 1).permute(1, 0, 2, 3)
            out.append((geo, trk))
        self.lat = out
        trk = torch.stack([t for _, t in out])  # (N,32,T,h,w)
        # the residual half varies far less than the visibility half: an unscaled MSE spends the DiT on visibility
        std = trk.transpose(0, 1).reshape(32, -1).std(1).clamp_min(1e-4).view(1, 32, 1, 1, 1)
        self.std = std if self.r["latent_std"] else torch.ones_like(std)
        self.log({"event": "latents", "clips": len(out), "seconds": round(time.time() - t, 1),
                  "std_residual": float(std[0, :16].mean()), "std_visibility": float(std[0, 16:].mean())})

    # ---------------------------------------------------------- one step of each stage
    def loss(self):
        net, r, rng, dev = self.net, self.r, self.rng, self.dev
        if self.stage == "vae":
            rgb, nrm, tgt, vis = crops(self.pool, rng, r["vae_batch"], dev, moving_frac=r["moving_crops"])
            l_rgb = F.mse_loss(net.vae.decode(net.vae.encode(rgb)), rgb)
            g, mv = tgt * DELTA_GAIN, data.moving_mask(tgt)
            l_del = residual_loss(net.vae.decode(net.vae.encode(g)), g, mv, r)
            l_pj = F.mse_loss(net.vae_pj.decode(net.vae_pj.encode(nrm)), nrm)
            l_vis = F.binary_cross_entropy_with_logits(net.vae_vis.decode(net.vae_vis.encode(vis_image(vis))).mean(1), vis)
            zero = residual_loss(torch.zeros_like(g), g, mv, r)
            return l_rgb + l_del + 10 * l_pj + 0.1 * l_vis, {"rgb": l_rgb, "delta": l_del, "delta_zero": zero,
                                                             "pj": l_pj, "vis_bce": l_vis}
        if self.stage in ("base", "lora"):
            if self.lat is None:
                self.cache_latents()
            idx = rng.integers(0, len(self.lat), r["dit_batch"])
            geo = torch.stack([self.lat[i][0] for i in idx])
            trk = torch.stack([self.lat[i][1] for i in idx]) / self.std
            out = net.dit(geo, net.null_context, self.cfg["timestep"]) / self.std
            l_d = F.mse_loss(out[:, :16], trk[:, :16])
            l_v = F.mse_loss(out[:, 16:], trk[:, 16:])
            return l_d + l_v, {"delta_lat": l_d, "vis_lat": l_v}
        rgb, nrm, tgt, vis = batch(self.pool, rng.integers(0, len(self.pool), r["e2e_batch"]), rng, dev)
        delta, logits = net(rgb, nrm)
        g, mv = tgt * DELTA_GAIN, data.moving_mask(tgt)
        l_d = residual_loss(delta, g, mv, r)
        l_v = F.binary_cross_entropy_with_logits(logits, vis)
        loss = l_d + 0.1 * l_v
        parts = {"delta": l_d, "delta_zero": residual_loss(torch.zeros_like(g), g, mv, r), "vis_bce": l_v}
        if r["ae_weight"] > 0 and r["ae_frames"] > 0:
            B, T = tgt.shape[:2]
            fr = torch.from_numpy(rng.integers(1, T, (B, r["ae_frames"]))).to(dev)
            pick = lambda x: torch.gather(x, 1, fr.view(B, -1, 1, 1, 1).expand(-1, -1, *x.shape[2:])).flatten(0, 1)
            sel = pick(g)
            l_ae = residual_loss(net.vae.decode(net.vae.encode(sel)), sel, pick(mv), r)
            loss = loss + r["ae_weight"] * l_ae
            parts["delta_ae"] = l_ae
        return loss, parts

    def train_step(self):
        total = self.r[self.stage + "_steps"]
        for g in self.opt.param_groups:
            g["lr"] = lr_at(LR[self.stage], self.step, total)
        loss, parts = self.loss()
        self.opt.zero_grad(set_to_none=True)
        loss.backward()
        torch.nn.utils.clip_grad_norm_([p for g in self.opt.param_groups for p in g["params"]], 1.0)
        self.opt.step()
        self.step += 1
        self.steps_done[self.stage] = self.step
        return {k: float(v.detach()) for k, v in parts.items()}

    # ---------------------------------------------------------- proxy metrics
    def evaluate(self, fit_steps=0):
        t = time.time()
        m = evaluate.proxy_metrics(self.net, range(data.SELECT_SEED0, data.SELECT_SEED0 + self.r["eval_clips"]),
                                   DELTA_GAIN, DELTA_GAIN, fit_steps=fit_steps, fit_clips=self.r["fit_clips"])
        self.log({"event": "eval", "stage": self.stage, "step": self.step, "global_step": self.global_step(),
                  "seconds": round(time.time() - t, 1), **{k: round(v, 4) for k, v in m.items()}})
        return m

    def global_step(self):
        return sum(self.steps_done.values())

    # ---------------------------------------------------------- state
    def state_tensors(self):
        """Weights, AdamW moments and torch RNG states as name -> CPU tensor."""
        t = {"model." + k: v for k, v in self.net.state_dict().items()}  # null_context is a buffer
        if self.opt is not None:
            names = [n for n, _ in self.params(self.stage)]
            for i, st in self.opt.state_dict()["state"].items():
                for k, v in st.items():
                    t[f"opt.{names[i]}.{k}"] = v if torch.is_tensor(v) else torch.tensor(v)
        t["rng.torch"] = torch.get_rng_state()
        if self.dev.type == "cuda":
            t["rng.cuda"] = torch.cuda.get_rng_state(self.dev)
        return {k: v.detach().cpu().contiguous() for k, v in t.items()}

    def save(self):
        """state.safetensors, written to a temp name and renamed over the old one."""
        tensors, compact = {}, {}
        for k, v in self.state_tensors().items():
            if v.dim() == 5 and v.shape[2] > 1 and not v[:, :, :-1].any():
                compact[k] = list(v.shape)
                v = v[:, :, -1].contiguous()  # the unused temporal slices are zero: keep the last
            tensors[k] = v
        meta = {"format": FORMAT, "recipe": self.r, "stage": self.stage, "step": self.step,
                "steps_done": self.steps_done, "global_step": self.global_step(),
                "rng": self.rng.bit_generator.state if self.rng is not None else None,
                "opt_groups": [{k: v for k, v in g.items() if k != "params"} for g in self.opt.param_groups]
                if self.opt is not None else None,
                "compact": compact, "threads": torch.get_num_threads(), "device": str(self.dev),
                "saved": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds")}
        self.folder.mkdir(parents=True, exist_ok=True)
        dst = self.folder / "state.safetensors"
        tmp = dst.with_name(f".state.{os.getpid()}.tmp")
        save_file(tensors, str(tmp), metadata={"run": json.dumps(meta)})
        os.chmod(tmp, 0o644)
        os.replace(tmp, dst)
        self.log({"event": "save", "stage": self.stage, "step": self.step, "global_step": self.global_step(),
                  "bytes": dst.stat().st_size})

    @staticmethod
    def read_state(folder):
        from safetensors import safe_open
        f = Path(folder) / "state.safetensors"
        with safe_open(str(f), "pt") as h:
            meta = json.loads(h.metadata()["run"])
        if meta.get("format") != FORMAT:
            sys.exit(f"{f}: state format {meta.get('format')}, this script reads {FORMAT}")
        tensors = load_file(str(f))
        for k, shape in meta["compact"].items():
            full = torch.zeros(shape, dtype=tensors[k].dtype)
            full[:, :, -1] = tensors[k]
            tensors[k] = full
        return meta, tensors

    def load(self, meta, tensors):
        """Restore a saved state (on this run's device)."""
        if meta["stage"] in ("lora", "e2e") or meta["stage"] == "done":
            self.net.dit.add_lora(self.r["lora_rank"], seed=self.r["seed"])
        model = {k[len("model."):]: v for k, v in tensors.items() if k.startswith("model.")}
        self.net.null_context = model["null_context"]  # its shape is the file's, not the (1, text_dim) placeholder
        self.net.load_state_dict(model, strict=True)
        self.net.to(self.dev)
        self.steps_done = meta["steps_done"]
        if meta["stage"] == "done":
            self.stage, self.step = "done", 0
            return
        self.enter(meta["stage"])
        self.step = meta["step"]
        self.rng.bit_generator.state = meta["rng"]
        names = [n for n, _ in self.params(self.stage)]
        sd = self.opt.state_dict()
        state = {}
        for i, n in enumerate(names):
            st = {k.rsplit(".", 1)[1]: v for k, v in tensors.items() if k.startswith(f"opt.{n}.")
                  and "." not in k[len(f"opt.{n}."):]}
            if st:
                state[i] = st
        sd["state"] = state
        for g, saved in zip(sd["param_groups"], meta["opt_groups"]):
            g.update({k: tuple(v) if isinstance(v, list) else v for k, v in saved.items()})
        self.opt.load_state_dict(sd)
        torch.set_rng_state(tensors["rng.torch"])
        if self.dev.type == "cuda" and "rng.cuda" in tensors:
            torch.cuda.set_rng_state(tensors["rng.cuda"], self.dev)

    # ---------------------------------------------------------- log
    def log(self, rec):
        rec = {"time": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"), **rec}
        line = json.dumps(rec)
        print(line, flush=True)
        if self.log_f is None:
            self.log_f = open(self.folder / "log.jsonl", "a")
        self.log_f.write(line + "\n")
        self.log_f.flush()


def trim_log(folder, global_step):
    """Drop the log's records of steps after the saved state (a stopped process did them; they
    are done again), written to a temp name and renamed."""
    f = Path(folder) / "log.jsonl"
    if not f.exists():
        return
    keep = [ln for ln in f.read_text().splitlines()
            if ln.strip() and json.loads(ln).get("global_step", 0) <= global_step]
    tmp = f.with_name(f".log.{os.getpid()}.tmp")
    tmp.write_text("".join(ln + "\n" for ln in keep))
    os.replace(tmp, f)


def train(run, a):
    """Train from the run's stage and step to the end (or until a stop): logs, evaluates and saves."""
    r = run.r
    stop = {"why": None}
    t_start = time.time()

    def on_signal(sig, _):
        stop["why"] = signal.Signals(sig).name

    old = {s: signal.signal(s, on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        t_save = time.time()
        while run.stage != "done":
            total = r[run.stage + "_steps"]
            t_log, n_log, acc, paused = time.time(), 0, {}, 0.0  # paused: eval and save time, not steps
            log_every = r["log_every"][run.stage]
            while run.step < total:
                if stop["why"] is None and a.stop_after_steps is not None and run.global_step() >= a.stop_after_steps:
                    stop["why"] = f"--stop-after-steps {a.stop_after_steps}"
                if stop["why"] is None and a.stop_after_min is not None and time.time() - t_start > a.stop_after_min * 60:
                    stop["why"] = f"--stop-after-min {a.stop_after_min}"
                if stop["why"] is not None:
                    raise Stop(stop["why"])
                parts = run.train_step()
                for k, v in parts.items():
                    acc[k] = acc.get(k, 0.0) + v
                n_log += 1
                if run.step % log_every == 0 or run.step == total:
                    dt = time.time() - t_log - paused
                    run.log({"event": "train", "stage": run.stage, "step": run.step, "global_step": run.global_step(),
                             "lr": run.opt.param_groups[0]["lr"], "steps_per_s": round(n_log / max(dt, 1e-9), 4),
                             **{k: round(v / n_log, 6) for k, v in acc.items()}})
                    t_log, n_log, acc, paused = time.time(), 0, {}, 0.0
                ev = r["eval_every"][run.stage]
                if r["eval_clips"] > 0 and ev > 0 and run.step % ev == 0 and run.step < total:
                    t = time.time()
                    run.evaluate()
                    paused += time.time() - t
                if a.save_min > 0 and time.time() - t_save > a.save_min * 60:
                    t = time.time()
                    run.save()
                    t_save = time.time()
                    paused += t_save - t
            # stage done: its final metrics (the decoder's own ceiling after the autoencoders), next stage
            if r["eval_clips"] > 0 and total > 0:
                run.evaluate(fit_steps=r["fit_steps"] if run.stage == "vae" else 0)
            nxt = next_stage(r, run.stage)
            if nxt is not None:
                run.log({"event": "stage", "stage": nxt, "global_step": run.global_step()})
                run.enter(nxt)
            else:
                run.stage, run.step, run.opt, run.rng = "done", 0, None, None
                run.log({"event": "stage", "stage": "done", "global_step": run.global_step()})
            run.save()
            t_save = time.time()
    except Stop as e:
        run.log({"event": "stop", "why": str(e), "stage": run.stage, "step": run.step,
                 "global_step": run.global_step()})
        run.save()
    finally:
        for s, h in old.items():
            signal.signal(s, h)


# ------------------------------------------------------------------ released files
def init_from_released(net, d, lora_rank):
    """Load files in the released layout (base + unmerged LoRA + heads + VAEs) into a training model."""
    d = Path(d)
    base = load_file(str(d / "base_dit.safetensors"))
    ck = load_file(str(d / "trackcraft3r.safetensors"))
    if delta_gain(d) != DELTA_GAIN:
        raise SystemExit(f"{d} was trained with a residual gain {delta_gain(d)}, this script uses {DELTA_GAIN}")
    net.dit.add_lora(lora_rank)
    with torch.no_grad():
        for k in net.dit.layout:
            net.dit.w(k).copy_(ck.get("pipe.dit." + k, base.get(k)))
        for k, p in net.dit.lora.items():
            p.copy_(ck["pipe.dit." + k.replace("__", ".") + ".default.weight"])
        for name, prefix in M.VAES:
            v = getattr(net, name)
            for k in v.layout:
                v.w(k).copy_(ck[prefix + k])
        net.vae.w("decoder.head.2.weight").mul_(DELTA_GAIN)  # undo the fold done at export
        net.vae.w("decoder.head.2.bias").mul_(DELTA_GAIN)
    net.null_context = load_file(str(d / "null_context.safetensors"))["null_context"]


def export(run, out):
    """The released layout in `out` (the residual VAE was trained on DELTA_GAIN x residual: the
    gain is folded out of its decoder head for the files), train_summary.json and the run's log."""
    net = run.net.to("cpu")
    heads = [net.vae.w(k) for k in ("decoder.head.2.weight", "decoder.head.2.bias")]
    keep = [h.detach().clone() for h in heads]
    with torch.no_grad():
        for h in heads:
            h.div_(DELTA_GAIN)
    try:
        net.save(out, run.r["lora_rank"])
    finally:
        with torch.no_grad():
            for h, k in zip(heads, keep):
                h.copy_(k)  # exactly the trained values again
    summary = {f"{s}_steps": run.steps_done[s] for s in STAGES}
    summary.update(clips=run.r["clips"], latent_clips=run.r["latent_clips"], delta_gain=DELTA_GAIN,
                   recipe=run.r, run=str(run.folder))
    (Path(out) / "train_summary.json").write_text(json.dumps(summary) + "\n")
    src = run.folder / "log.jsonl"
    if src.exists():
        (Path(out) / "train_log.jsonl").write_text(src.read_text())


def write_baseline(run):
    """baseline.json: the proxy metrics of the shipped model on the run's model-selection clips."""
    f = run.folder / "baseline.json"
    if f.exists() or run.r["eval_clips"] <= 0:
        return
    net = M.load_released(SHIPPED)
    m = evaluate.proxy_metrics(net, range(data.SELECT_SEED0, data.SELECT_SEED0 + run.r["eval_clips"]),
                               delta_gain(SHIPPED), 1.0, fit_steps=run.r["fit_steps"], fit_clips=run.r["fit_clips"])
    f.write_text(json.dumps({"model": "crates/trackcraft3r/assets/demo (shipped)",
                             "seeds": [data.SELECT_SEED0, data.SELECT_SEED0 + run.r["eval_clips"] - 1],
                             **{k: round(v, 4) for k, v in m.items()}}, indent=1) + "\n")


def status(folder):
    """The saved state's stage and step, the latest eval record and the recent steps/s."""
    from safetensors import safe_open
    with safe_open(str(Path(folder) / "state.safetensors"), "pt") as h:
        meta = json.loads(h.metadata()["run"])
    recs = [json.loads(ln) for ln in (Path(folder) / "log.jsonl").read_text().splitlines() if ln.strip()]
    rates = [r["steps_per_s"] for r in recs if r.get("event") == "train" and r.get("stage") == meta["stage"]][-20:]
    ev = [r for r in recs if r.get("event") == "eval"]
    out = {"stage": meta["stage"], "step": meta["step"], "of": meta["recipe"].get(meta["stage"] + "_steps"),
           "steps_done": meta["steps_done"], "saved": meta["saved"], "device": meta["device"],
           "steps_per_s": round(float(np.median(rates)), 4) if rates else None,
           "last_eval": ev[-1] if ev else None}
    base = Path(folder) / "baseline.json"
    if base.exists():
        out["baseline"] = json.loads(base.read_text())
    print(json.dumps(out, indent=1))
    return out


def recipe_from(a):
    return {"vae_dim": a.vae_dim, "clips": a.clips, "latent_clips": a.latent_clips, "data": a.data,
            "vae_steps": a.vae_steps, "base_steps": a.base_steps, "lora_steps": a.lora_steps, "e2e_steps": a.e2e_steps,
            "vae_batch": a.vae_batch, "dit_batch": a.dit_batch, "e2e_batch": a.e2e_batch, "lora_rank": a.lora_rank,
            "moving_weight": a.moving_weight, "static_weight": a.static_weight, "moving_crops": a.moving_crops,
            "latent_std": a.latent_std, "ae_weight": a.ae_weight, "ae_frames": a.ae_frames, "seed": a.seed,
            "eval_clips": a.eval_clips, "fit_steps": a.fit_steps, "fit_clips": a.fit_clips,
            "eval_every": dict(zip(STAGES, a.eval_every)), "log_every": dict(zip(STAGES, a.log_every))}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--run", required=True, help="the run folder (state.safetensors, log.jsonl, baseline.json)")
    ap.add_argument("--new", action="store_true", help="start the run with the recipe below (the folder must not hold a state)")
    ap.add_argument("--init", metavar="DIR", help="with --new: start from files in the released layout (assets/demo) "
                                                  "and train only the end-to-end stage")
    ap.add_argument("--export", metavar="DIR", help="write the state's model in the released layout to DIR and exit")
    ap.add_argument("--status", action="store_true", help="print the saved state's stage, step, last metrics and exit")
    ap.add_argument("--device", default="cpu", help="cpu or cuda (the state moves between them)")
    ap.add_argument("--threads", type=int, default=1, help="CPU threads (results on the CPU depend on it)")
    ap.add_argument("--save-min", type=float, default=5.0, help="save the state every this many minutes")
    ap.add_argument("--stop-after-min", type=float, help="stop (and save) after this many minutes")
    ap.add_argument("--stop-after-steps", type=int, help="stop (and save) when the run's total step count reaches this")
    ap.add_argument("--ram-clips", type=int, default=256, help="training clips kept in memory")
    ap.add_argument("--no-baseline", action="store_true", help="with --new: skip baseline.json (the shipped model's metrics)")
    g = ap.add_argument_group("recipe (with --new; a continued run keeps its own)")
    g.add_argument("--vae-dim", type=int, default=8, help="VAE base width (all three)")
    g.add_argument("--clips", type=int, default=2000, help="training clips (seeds 1e6..)")
    g.add_argument("--latent-clips", type=int, default=600, help="clips whose latents train the DiT stages")
    g.add_argument("--data", default="/tmp/tc3r_train", help="where the generated training clips are cached")
    g.add_argument("--vae-steps", type=int, default=4000)
    g.add_argument("--base-steps", type=int, default=3000)
    g.add_argument("--lora-steps", type=int, default=500)
    g.add_argument("--e2e-steps", type=int, default=6000)
    g.add_argument("--vae-batch", type=int, default=8, help="crops per autoencoder step")
    g.add_argument("--dit-batch", type=int, default=8)
    g.add_argument("--e2e-batch", type=int, default=8)
    g.add_argument("--lora-rank", type=int, default=8)
    g.add_argument("--moving-weight", type=float, default=3.0, help="moving pixels weigh 1 + this in the residual MSE")
    g.add_argument("--static-weight", type=float, default=1.0, help="the background term: this x the static pixels' MSE")
    g.add_argument("--moving-crops", type=float, default=0.5, help="share of the autoencoder crops centred on a moving pixel")
    g.add_argument("--latent-std", type=int, default=1, choices=(0, 1),
                   help="DiT stages: divide each target latent channel (and the prediction) by its std")
    g.add_argument("--ae-weight", type=float, default=0.5, help="e2e: weight of the residual autoencoder's loss")
    g.add_argument("--ae-frames", type=int, default=2, help="e2e: frames per clip for that loss")
    g.add_argument("--seed", type=int, default=0)
    g.add_argument("--eval-clips", type=int, default=8, help="model-selection clips of the proxy metrics (0: none)")
    g.add_argument("--fit-steps", type=int, default=100, help="latent-fit steps of the decoder ceiling after the vae stage")
    g.add_argument("--fit-clips", type=int, default=2, help="clips of that decoder ceiling (the first eval clips)")
    g.add_argument("--eval-every", type=int, nargs=4, default=[1000, 1000, 250, 200], metavar=("VAE", "BASE", "LORA", "E2E"))
    g.add_argument("--log-every", type=int, nargs=4, default=[20, 50, 50, 5], metavar=("VAE", "BASE", "LORA", "E2E"))
    a = ap.parse_args(argv)
    torch.set_num_threads(a.threads)
    dev = torch.device(a.device)
    folder = Path(a.run)
    exists = (folder / "state.safetensors").exists()
    if a.status:
        if not exists:
            ap.error(f"{folder} holds no state.safetensors")
        return status(folder)
    if a.new:
        if exists:
            ap.error(f"{folder} already holds a run: continue it without --new, or pick another folder")
        recipe = recipe_from(a)
        if a.init:
            cfg = json.loads((Path(a.init) / "config.json").read_text())
            recipe.update(vae_steps=0, base_steps=0, lora_steps=0, init=str(a.init), vae_dim=cfg["vae"]["dim"],
                          lora_rank=cfg["lora"]["rank"])
        first = next_stage(recipe)
        if first is None:
            ap.error("the recipe has no steps to train")
        folder.mkdir(parents=True, exist_ok=True)
        trim_log(folder, -1)  # a folder without a state: no log records to keep
        run = Run(folder, recipe, dev, a.ram_clips)
        if a.init:
            init_from_released(run.net, a.init, recipe["lora_rank"])
        run.net.to(dev)
        run.log({"event": "new", "recipe": recipe, "device": str(dev), "threads": a.threads})
        if not a.no_baseline:
            write_baseline(run)
        run.enter(first)
        run.save()
    else:
        if not exists:
            ap.error(f"{folder} holds no state.safetensors: start a run with --new")
        meta, tensors = Run.read_state(folder)
        if not a.export:
            trim_log(folder, meta["global_step"])
        run = Run(folder, meta["recipe"], dev, a.ram_clips)
        run.load(meta, tensors)
        if a.export:
            export(run, a.export)
            print(f"exported {folder} ({meta['global_step']} steps, stage {meta['stage']}) to {a.export}")
            return run
        if meta["threads"] != a.threads and dev.type == "cpu":
            print(f"note: the state was saved with {meta['threads']} threads, this process uses {a.threads}: "
                  "CPU results stay correct but are no longer bit-identical to an unbroken run", flush=True)
        run.log({"event": "resume", "stage": meta["stage"], "step": meta["step"], "global_step": meta["global_step"],
                 "device": str(dev), "threads": a.threads, "saved_on": meta["device"]})
    if a.export:
        export(run, a.export)
        return run
    train(run, a)
    return run


if __name__ == "__main__":
    main()
