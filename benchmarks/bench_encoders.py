"""Segment-encoder throughput: clips/s of the local and Ray engines, and decode frames/s.

CPU (default): a generated LeRobot v3.0 dataset (1,000 episodes, small frames, ~3 segments
each; cached under --cache), a tiny randomly initialised V-JEPA 2 (same class as the real
model) and the proprio encoder. Each engine is compared with a simple reference in the same
run: a per-segment loop (one read_frames call and one batch-of-1 forward per segment) for the
clip encoder, and the local engine for Ray.

GPU (prepared, run only where a GPU is lent): ``--device cuda --model-size vitl`` builds
V-JEPA 2 ViT-L (crop 256, 8 frames) with random weights in bf16, measures model clips/s at
batch 32/64/128 on synthetic clips and the fraction of the card's bf16 matrix rate (about
0.7 TFLOP per clip), then the whole local pipeline (decode included) on a generated dataset
with 256 px frames, and projects the time for Bridge-scale (160K segments).

    .venv/bin/python benchmarks/bench_encoders.py                      # CPU tables
    .venv/bin/python benchmarks/bench_encoders.py --episodes 200 --no-ray
    .venv/bin/python benchmarks/bench_encoders.py --device cuda --model-size vitl --episodes 300
"""

from __future__ import annotations

import argparse
import logging
import os
import sys
import time
from pathlib import Path
from typing import Any

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")
os.environ.setdefault("HF_HUB_OFFLINE", "1")

import numpy as np  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))

TINY = {
    "hidden_size": 32,
    "num_hidden_layers": 2,
    "num_attention_heads": 2,
    "mlp_ratio": 2.0,
    "crop_size": 32,
    "frames_per_clip": 8,
    "pred_hidden_size": 16,
    "pred_num_hidden_layers": 1,
    "pred_num_attention_heads": 2,
    "num_pooler_layers": 1,
}
FLOP_PER_CLIP_VITL = 0.7e12  # 8 frames, 256 px, ViT-L encoder (forward)
BRIDGE_SEGMENTS = 160_000


def dataset(cache: Path, episodes: int, image: int) -> Path:
    from factories import make_dataset

    root = cache / f"ds-{episodes}-{image}px"
    if not (root / "meta" / "info.json").is_file():
        t = time.perf_counter()
        make_dataset(
            root, n_episodes=episodes, image_size=(image, image), episodes_per_file=100, seed=0
        )
        print(f"generated {root} in {time.perf_counter() - t:.1f} s", flush=True)
    return root


def build_vjepa2(size: str, device: str, batch: int) -> Any:
    import torch
    from transformers import VJEPA2Config, VJEPA2Model

    from sieve.encoders.vjepa2 import VJEPA2Encoder

    torch.manual_seed(0)
    cfg = VJEPA2Config(**TINY) if size == "tiny" else VJEPA2Config()  # defaults: ViT-L/256
    model = VJEPA2Model(cfg)
    return VJEPA2Encoder(model=model, device=device, batch_size=batch)


def timed(fn: Any) -> tuple[Any, float]:
    t = time.perf_counter()
    out = fn()
    return out, time.perf_counter() - t


def reference_clip_loop(reader: Any, spans: dict[int, list[tuple[int, int]]], enc: Any) -> Any:
    """Simple reference: per segment one read_frames call and one batch-of-1 forward."""
    from sieve.encoders import _clips

    out = []
    for ep in sorted(spans):
        for s, e in spans[ep]:
            frames = reader.read_frames(ep, enc.camera_, _clips.sample_indices(s, e, 8))
            clip = _clips.resize_crop(frames[None], shortest_edge=enc.shortest_edge, crop=enc.crop)
            out.append(enc.encode_clips(clip))
    return np.concatenate(out)


def decode_rates(reader: Any, spans: dict[int, list[tuple[int, int]]], cam: str) -> list[str]:
    from sieve.encoders import _clips

    eps = sorted(spans)
    n, t0 = 0, time.perf_counter()
    for ep in eps:
        idx = np.unique(np.concatenate([_clips.sample_indices(s, e, 8) for s, e in spans[ep]]))
        n += len(reader.read_frames(ep, cam, idx))
    sampled = n / (time.perf_counter() - t0)
    m, t0 = 0, time.perf_counter()
    for ep in eps[:200]:
        m += len(reader.read_frames(ep, cam, np.arange(reader.episode_length(ep))))
    full = m / (time.perf_counter() - t0)
    k = min(200, len(eps))
    return [
        f"| decode, 8 sampled frames/segment | {n} frames | {sampled:,.0f} frames/s | |",
        f"| decode, every frame of {k} episodes | {m} frames | {full:,.0f} frames/s | |",
    ]


def model_rates(
    enc: Any, batches: list[int], peak_tflops: float, vitl: bool, reps: int
) -> list[str]:
    """Model-only clips/s on synthetic uint8 clips (host-to-device copy included)."""
    import torch

    def sync() -> None:
        if enc.device_ == "cuda":
            torch.cuda.synchronize()

    rows = []
    crop = enc.crop
    for b in batches:
        clips = np.random.default_rng(0).integers(0, 256, (b, 8, crop, crop, 3), dtype=np.uint8)
        enc.encode_clips(clips)  # warm-up (allocations, kernels)
        sync()
        t = time.perf_counter()
        for _ in range(reps):
            enc.encode_clips(clips)
        sync()
        rate = reps * b / (time.perf_counter() - t)
        bridge = BRIDGE_SEGMENTS / rate / 60
        frac = (
            f"{100 * rate * FLOP_PER_CLIP_VITL / (peak_tflops * 1e12):.1f}% of"
            f" {peak_tflops:g} TFLOP/s bf16"
            if vitl
            else "n/a (tiny model)"
        )
        rows.append(
            f"| model only ({enc.device_}, {enc.precision_}), batch {b} | {reps * b} clips"
            f" | {rate:,.1f} clips/s | {frac}; Bridge 160K: {bridge:.1f} min |"
        )
    return rows


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument("--episodes", type=int, default=1000)
    p.add_argument("--image", type=int, default=None, help="frame size (default 32; 256 on cuda)")
    p.add_argument("--device", default="cpu", choices=["cpu", "cuda"])
    p.add_argument("--model-size", default="tiny", choices=["tiny", "vitl"])
    p.add_argument("--batch-size", type=int, default=32)
    p.add_argument("--gpu-batches", default="32,64,128")
    p.add_argument("--peak-tflops", type=float, default=989.0, help="bf16 dense (H100 SXM: 989)")
    p.add_argument("--model-rates", action="store_true", help="model-only rates also on CPU")
    p.add_argument("--reps", type=int, default=5, help="repetitions per model-only batch")
    p.add_argument("--no-ray", action="store_true")
    p.add_argument("--decode-workers", type=int, default=1, help="local engine decode threads")
    p.add_argument("--reference-episodes", type=int, default=200)
    p.add_argument("--cache", type=Path, default=Path("/tmp/sieve-bench"))
    args = p.parse_args()
    logging.basicConfig(level=logging.WARNING)

    import torch
    from threadpoolctl import threadpool_limits

    from sieve.encoders import make_encoder
    from sieve.encoders.embed import run_embedding, spans_by_episode
    from sieve.io.dispatch import open_dataset
    from sieve.stages.segmentation import segment_dataset

    torch.set_num_threads(1)
    threadpool_limits(1)
    image = args.image or (256 if args.device == "cuda" else 32)
    reader = open_dataset(dataset(args.cache, args.episodes, image))
    segments = segment_dataset(reader)
    spans = spans_by_episode(segments)
    n_seg = segments.num_rows
    print(
        f"\ndataset: {reader.num_episodes} episodes, {reader.num_frames} frames, {n_seg} segments,"
        f" {image}x{image} px; torch threads 1; machine: {os.cpu_count()} cores (shared)\n"
    )
    rows = ["| what | work | rate | vs reference |", "|---|---|---|---|"]

    enc = build_vjepa2(args.model_size, args.device, args.batch_size)
    local, t_local = timed(
        lambda: run_embedding(reader, segments, enc, decode_workers=args.decode_workers)
    )
    local_rate = n_seg / t_local
    rows.append(
        f"| vjepa2-{args.model_size} local engine (batch {args.batch_size},"
        f" {args.decode_workers} decode thread(s))"
        f" | {n_seg} clips in {t_local:.1f} s | {local_rate:,.1f} clips/s | |"
    )
    ref_eps = sorted(spans)[: max(1, args.reference_episodes)]
    ref_spans = {ep: spans[ep] for ep in ref_eps}
    ref_n = sum(len(v) for v in ref_spans.values())
    ref, t_ref = timed(lambda: reference_clip_loop(reader, ref_spans, enc))
    ref_rate = ref_n / t_ref
    mask = np.isin(local.features.episode_index, ref_eps)
    err = float(np.abs(ref - local.features.values[mask]).max())
    rows.append(
        f"| vjepa2-{args.model_size} reference per-segment loop ({len(ref_eps)} episodes)"
        f" | {ref_n} clips in {t_ref:.1f} s | {ref_rate:,.1f} clips/s |"
        f" local = {local_rate / ref_rate:.2f}x reference (max |diff| {err:.1e}) |"
    )

    prop = make_encoder("proprio")
    plocal, t_plocal = timed(lambda: run_embedding(reader, segments, prop))
    rows.append(
        f"| proprio local engine (fit + encode) | {n_seg} segments in {t_plocal:.1f} s"
        f" | {n_seg / t_plocal:,.0f} clips/s | |"
    )

    if not args.no_ray:
        import ray

        from sieve.encoders.ray_engine import RayEngine

        _, t_init = timed(
            lambda: ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
        )
        rows.append(f"| Ray start-up (local, 2 CPUs; paid once per run) | | {t_init:.1f} s | |")
        gpus = 1.0 if args.device == "cuda" else 0.0
        engine = RayEngine(
            num_actors=1, actor_num_cpus=0.5, actor_num_gpus=gpus, episodes_per_task=16
        )
        for name, make, base, base_rate in [
            (
                "vjepa2-" + args.model_size,
                lambda: build_vjepa2(args.model_size, args.device, args.batch_size),
                local,
                local_rate,
            ),
            ("proprio", lambda: make_encoder("proprio"), plocal, n_seg / t_plocal),
        ]:
            res, t_ray = timed(
                lambda make=make: run_embedding(reader, segments, make(), engine=engine)
            )
            same = float(np.abs(res.features.values - base.features.values).max())
            rows.append(
                f"| {name} Ray engine (local Ray, 2 CPUs, 1 actor @0.5 CPU)"
                f" | {n_seg} clips in {t_ray:.1f} s | {n_seg / t_ray:,.1f} clips/s |"
                f" {n_seg / t_ray / base_rate:.2f}x local (max |diff| {same:.1e}) |"
            )

    rows.extend(decode_rates(reader, spans, reader.cameras[0]))
    if args.device == "cuda" or args.model_rates:
        batches = [int(b) for b in args.gpu_batches.split(",")]
        vitl = args.model_size == "vitl"
        rows.extend(model_rates(enc, batches, args.peak_tflops, vitl, args.reps))
    if args.device == "cuda":
        bridge = BRIDGE_SEGMENTS / local_rate / 60
        rows.append(f"| end-to-end local pipeline projection | Bridge 160K: {bridge:.1f} min | | |")
    print("\n".join(rows))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
