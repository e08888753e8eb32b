#!/usr/bin/env python3
"""Write the DINOv3 test fixtures of minav-encoders from Hugging Face transformers.

Run from the repository root (it writes under minav-encoders/testdata/):

    PYTHONHASHSEED=0 python minav-encoders/tools/make_dinov3_fixtures.py

Needs torch, transformers, torchvision, safetensors, numpy and Pillow (pip). Every file is
deterministic for the pinned versions recorded in each `meta.json`.

Model fixtures (testdata/dinov3/<name>/):
  config.json         Hub-style DINOv3ViTConfig keys (what facebook/dinov3-*-pretrain-lvd1689m carry)
  model.safetensors   random float32 weights in the Hub key layout ("layer.N.", or "model.layer.N."
                      for the `prefixed` fixture); every tensor non-trivial so a dropped or mis-wired
                      tensor shows up
  cases.safetensors   per case C: C.pixel_values [B,3,H,W], C.last_hidden_state, C.pooler_output,
                      C.rope_cos / C.rope_sin [h*w, head_dim]
  meta.json           versions, config, shapes, eager-vs-sdpa and fp32-vs-fp64 noise floors

Preprocessing fixtures (testdata/preprocess/):
  <image>.png         small synthetic RGB images (gradients, edges, noise)
  expected.safetensors  "<image>.<H>x<W>": DINOv3ViTImageProcessor output [1,3,H,W] for that size;
                      "<image>.<H>x<W>.tiny_pooler": the `tiny` model's pooler_output on it
"""
import hashlib
import json
import os

import numpy as np
import torch
import torchvision
import transformers
from PIL import Image
from safetensors.torch import save_file
from transformers import DINOv3ViTConfig, DINOv3ViTImageProcessor, DINOv3ViTModel

ROOT = os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "testdata")

MODELS = {
    # GELU MLP block, like ViT-S/16, ViT-B/16 and ViT-L/16
    "tiny": dict(hidden=32, layers=2, heads=2, intermediate=64, gated=False, registers=4,
                 cases=["1x64x64", "2x48x80", "1x50x70"]),
    # SwiGLU block, like ViT-S+/16 and ViT-H+/16
    "tiny_gated": dict(hidden=32, layers=2, heads=2, intermediate=48, gated=True, registers=4,
                       cases=["1x64x64", "2x48x80", "1x50x70"]),
    # the 24-block tensor inventory of ViT-L/16 (415 tensors) at tiny width
    "deep24": dict(hidden=16, layers=24, heads=2, intermediate=32, gated=False, registers=4,
                   cases=["1x32x48"]),
    # another register count, three heads, and transformers-5 "model.layer.N." keys in the file
    "prefixed": dict(hidden=24, layers=1, heads=3, intermediate=40, gated=False, registers=1,
                     cases=["1x32x32", "1x17x35"], prefix="model."),
}
IMAGES = {"scene": (200, 150), "small": (40, 30)}  # name: (width, height)
SIZES = {"scene": [(96, 112), (128, 160)], "small": [(64, 64), (20, 48)]}  # (height, width)


def hub_config(m):
    return {
        "architectures": ["DINOv3ViTModel"], "attention_dropout": 0.0, "drop_path_rate": 0.0,
        "hidden_act": "silu" if m["gated"] else "gelu", "hidden_size": m["hidden"], "image_size": 224,
        "initializer_range": 0.02, "intermediate_size": m["intermediate"], "key_bias": False,
        "layer_norm_eps": 1e-5, "layerscale_value": 1.0, "mlp_bias": True, "model_type": "dinov3_vit",
        "num_attention_heads": m["heads"], "num_channels": 3, "num_hidden_layers": m["layers"],
        "num_register_tokens": m["registers"], "patch_size": 16, "pos_embed_jitter": None,
        "pos_embed_rescale": 2.0, "pos_embed_shift": None, "proj_bias": True, "query_bias": True,
        "rope_theta": 100.0, "torch_dtype": "float32", "use_gated_mlp": m["gated"], "value_bias": True,
    }


def hub_key(k):
    return k[len("model."):] if k.startswith("model.layer.") else k


def random_weights(model, seed):
    g = torch.Generator().manual_seed(seed)
    sd = {hub_key(k): v for k, v in model.state_dict().items()}
    out = {}
    for k in sorted(sd):
        shape = sd[k].shape
        n = torch.randn(shape, generator=g, dtype=torch.float64)
        if k.endswith("patch_embeddings.weight"):
            t = n / (shape[1] * shape[2] * shape[3]) ** 0.5
        elif k.endswith("proj.weight"):
            t = n / shape[1] ** 0.5
        elif k.endswith("lambda1"):
            t = 0.4 + 0.15 * n
        elif "norm" in k and k.endswith(".weight"):
            t = 1.0 + 0.2 * n
        elif k.endswith(".bias"):
            t = 0.2 * n
        elif k.endswith(("cls_token", "register_tokens", "mask_token")):
            t = 0.5 * n
        else:
            raise KeyError(f"unexpected parameter {k}")
        out[k] = t.to(torch.float32).contiguous()
    return out


def sha256(path):
    with open(path, "rb") as f:
        return hashlib.sha256(f.read()).hexdigest()


def versions():
    return {"torch": torch.__version__, "transformers": transformers.__version__,
            "torchvision": torchvision.__version__, "numpy": np.__version__}


def make_model(name, m, seed):
    out = os.path.join(ROOT, "dinov3", name)
    os.makedirs(out, exist_ok=True)
    cfg = hub_config(m)
    with open(os.path.join(out, "config.json"), "w") as f:
        json.dump(cfg, f, indent=2, sort_keys=True)
        f.write("\n")
    weights = random_weights(DINOv3ViTModel(DINOv3ViTConfig.from_pretrained(out)), seed)
    save_file(weights, os.path.join(out, "model.safetensors"), metadata={"format": "pt"})
    model, info = DINOv3ViTModel.from_pretrained(out, attn_implementation="eager", output_loading_info=True)
    bad = {k: v for k, v in info.items() if v}
    assert not bad, f"transformers did not load {name} cleanly: {bad}"
    model.eval()
    sdpa = DINOv3ViTModel.from_pretrained(out, attn_implementation="sdpa").eval()
    f64 = DINOv3ViTModel.from_pretrained(out, attn_implementation="eager").eval().double()
    if m.get("prefix"):  # rewrite the file with transformers-5 in-memory names
        weights = {(m["prefix"] + k if k.startswith("layer.") else k): v for k, v in weights.items()}
        save_file(weights, os.path.join(out, "model.safetensors"), metadata={"format": "pt"})

    g = torch.Generator().manual_seed(seed + 1)
    tensors, cases = {}, {}
    for case in m["cases"]:
        b, h, w = (int(v) for v in case.split("x"))
        c = f"b{b}_{h}x{w}"
        px = torch.randn(b, 3, h, w, generator=g, dtype=torch.float32)
        with torch.no_grad():
            o = model(pixel_values=px)
            o_sdpa = sdpa(pixel_values=px)
            o64 = f64(pixel_values=px.double())
            cos, sin = model.rotary_emb(px) if hasattr(model, "rotary_emb") else model.rope_embeddings(px)
        lhs = o.last_hidden_state.clone()
        assert torch.equal(o.pooler_output, lhs[:, 0])
        tensors.update({f"{c}.pixel_values": px.contiguous(), f"{c}.last_hidden_state": lhs,
                        f"{c}.pooler_output": o.pooler_output.clone(), f"{c}.rope_cos": cos.clone(),
                        f"{c}.rope_sin": sin.clone()})
        cases[c] = {"shape": list(lhs.shape),
                    "eager_vs_sdpa": float((o_sdpa.last_hidden_state - lhs).abs().max()),
                    "fp32_vs_fp64": float((o64.last_hidden_state - lhs.double()).abs().max())}
    save_file(tensors, os.path.join(out, "cases.safetensors"), metadata={"format": "pt"})
    meta = {"generator": "minav-encoders/tools/make_dinov3_fixtures.py", "seed": seed, **versions(),
            "reference": "DINOv3ViTModel.from_pretrained(dir, attn_implementation='eager').eval(), fp32, CPU",
            "weight_tensors": len(weights), "params": int(sum(v.numel() for v in weights.values())),
            "cases": cases,
            "sha256": {f: sha256(os.path.join(out, f)) for f in ("config.json", "model.safetensors", "cases.safetensors")}}
    with open(os.path.join(out, "meta.json"), "w") as f:
        json.dump(meta, f, indent=2)
        f.write("\n")
    print(f"{name}: {len(weights)} tensors, cases {cases}")
    return model


def synthetic_image(w, h, seed):
    rng = np.random.default_rng(seed)
    y, x = np.mgrid[0:h, 0:w].astype(np.float64)
    r = 127 + 120 * np.sin(x / 7.0) * np.cos(y / 11.0)
    g = 255 * x / max(w - 1, 1)
    b = np.where((x // 8 + y // 8) % 2 == 0, 230.0, 20.0)
    img = np.stack([r, g, b], -1) + rng.normal(0, 12, (h, w, 3))
    return np.clip(np.round(img), 0, 255).astype(np.uint8)


def make_preprocess(tiny):
    out = os.path.join(ROOT, "preprocess")
    os.makedirs(out, exist_ok=True)
    tensors, meta = {}, {}
    for i, (name, (w, h)) in enumerate(IMAGES.items()):
        path = os.path.join(out, f"{name}.png")
        Image.fromarray(synthetic_image(w, h, 10 + i)).save(path, optimize=False, compress_level=9)
        img = Image.open(path).convert("RGB")
        for (th, tw) in SIZES[name]:
            proc = DINOv3ViTImageProcessor(size={"height": th, "width": tw})
            px = proc(images=img, return_tensors="pt")["pixel_values"].contiguous()
            assert px.shape == (1, 3, th, tw), px.shape
            key = f"{name}.{th}x{tw}"
            tensors[key] = px
            with torch.no_grad():
                tensors[f"{key}.tiny_pooler"] = tiny(pixel_values=px).pooler_output.clone()
            meta[key] = {"image": f"{name}.png", "image_size": [h, w], "size": [th, tw]}
    save_file(tensors, os.path.join(out, "expected.safetensors"), metadata={"format": "pt"})
    os.chmod(os.path.join(out, "expected.safetensors"), 0o644)
    proc = DINOv3ViTImageProcessor()
    meta = {"generator": "minav-encoders/tools/make_dinov3_fixtures.py", **versions(),
            "processor": "DINOv3ViTImageProcessor(size={height, width}), other settings default",
            "defaults": {"image_mean": list(proc.image_mean), "image_std": list(proc.image_std),
                         "rescale_factor": proc.rescale_factor, "resample": int(proc.resample)},
            "cases": meta}
    with open(os.path.join(out, "meta.json"), "w") as f:
        json.dump(meta, f, indent=2)
        f.write("\n")
    print(f"preprocess: {sorted(tensors)}")


def main():
    torch.manual_seed(0)
    models = {name: make_model(name, m, seed) for seed, (name, m) in enumerate(MODELS.items())}
    make_preprocess(models["tiny"])


if __name__ == "__main__":
    main()
