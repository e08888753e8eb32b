#!/usr/bin/env python3
"""PyTorch side of bench/compare.sh: DINOv3ViTModel forward at 224x224, float32, random
weights, CPU, through the transformers image processor on 640x480 frames (like the Rust bench's
Encoder::encode). One JSON line per batch size: median seconds per batch of the timed runs, and
the process's CPU time over wall time (about 2.0 on an idle 2-core machine).

    python dinov3_torch.py [--threads 2] [--model vits16|vitl16] [--batches 1,16] [--runs 5] [--save DIR]

--save DIR writes the random model (config.json + model.safetensors, Hub layout) so the Rust
bench runs the very same weights.
"""
import argparse
import json
import resource
import time

import numpy as np
import torch
from transformers import DINOv3ViTConfig, DINOv3ViTImageProcessor, DINOv3ViTModel

PRESETS = {
    "vits16": dict(hidden_size=384, intermediate_size=1536, num_hidden_layers=12, num_attention_heads=6),
    "vitl16": dict(hidden_size=1024, intermediate_size=4096, num_hidden_layers=24, num_attention_heads=16),
}


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--model", default="vits16", choices=sorted(PRESETS))
    ap.add_argument("--batches", default="1,16")
    ap.add_argument("--runs", type=int, default=5)
    ap.add_argument("--save", help="write the random model here (save_pretrained)")
    a = ap.parse_args()
    torch.set_num_threads(a.threads)
    torch.manual_seed(0)
    cfg = DINOv3ViTConfig(patch_size=16, num_register_tokens=4, image_size=224, **PRESETS[a.model])
    cfg._attn_implementation = "sdpa"
    model = DINOv3ViTModel(cfg).eval()
    if a.save:
        model.save_pretrained(a.save)
    proc = DINOv3ViTImageProcessor()
    rng = np.random.default_rng(1)
    for b in (int(v) for v in a.batches.split(",")):
        frames = [rng.integers(0, 256, (480, 640, 3), dtype=np.uint8) for _ in range(b)]
        with torch.inference_mode():
            model(**proc(images=frames, return_tensors="pt"))
            times, cpu = [], []
            for _ in range(a.runs):
                t0, c0 = time.perf_counter(), time.process_time()
                model(**proc(images=frames, return_tensors="pt"))
                times.append(time.perf_counter() - t0)
                cpu.append((time.process_time() - c0) / times[-1])
        t = sorted(times)[len(times) // 2]
        print(json.dumps({"impl": "pytorch", "torch": torch.__version__, "model": a.model, "batch": b,
                          "runs": a.runs, "s_per_batch": round(t, 4), "img_per_s": round(b / t, 2),
                          "cpu_per_wall": round(sorted(cpu)[len(cpu) // 2], 2),
                          "peak_rss_mib": round(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024)}), flush=True)


if __name__ == "__main__":
    main()
