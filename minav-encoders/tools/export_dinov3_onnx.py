#!/usr/bin/env python3
"""Export a DINOv3 ViT checkpoint (a Hugging Face directory with config.json and
model.safetensors) to ONNX for minav's OnnxEncoder.

    python export_dinov3_onnx.py --model facebook-dinov3-vits16/ --out dinov3-vits16-224.onnx --size 224x224

The graph takes `pixel_values` [batch, 3, H, W] (already normalised: use minav's DINOv3
preprocessing, ImageNet statistics) and returns `last_hidden_state` [batch, 1+R+h*w, D] and
`pooler_output` [batch, D]. The batch axis is dynamic; H and W are fixed by --size because the
RoPE tables depend on the patch grid. Needs torch, transformers, onnx and onnxscript (pip).
The test fixture testdata/dinov3/tiny/model.onnx was made with
    python minav-encoders/tools/export_dinov3_onnx.py --model minav-encoders/testdata/dinov3/tiny \
        --out minav-encoders/testdata/dinov3/tiny/model.onnx --size 64x64
"""
import argparse

import torch
from transformers import DINOv3ViTModel


class Wrapped(torch.nn.Module):
    def __init__(self, model):
        super().__init__()
        self.model = model

    def forward(self, pixel_values):
        out = self.model(pixel_values=pixel_values)
        return out.last_hidden_state, out.pooler_output


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--model", required=True, help="directory with config.json and model.safetensors")
    ap.add_argument("--out", required=True, help="ONNX file to write")
    ap.add_argument("--size", default="224x224", help="HxW input size (default 224x224)")
    ap.add_argument("--opset", type=int, default=18)
    a = ap.parse_args()
    h, w = (int(v) for v in a.size.lower().split("x"))
    model = DINOv3ViTModel.from_pretrained(a.model, attn_implementation="eager").eval()
    dummy = torch.zeros(2, 3, h, w)
    batch = torch.export.Dim("batch", min=1, max=4096)
    torch.onnx.export(
        Wrapped(model), (dummy,), a.out,
        input_names=["pixel_values"], output_names=["last_hidden_state", "pooler_output"],
        dynamic_shapes={"pixel_values": {0: batch}}, opset_version=a.opset, dynamo=True,
        external_data=False,
    )
    print(f"wrote {a.out}: pixel_values [batch, 3, {h}, {w}] -> last_hidden_state, pooler_output")


if __name__ == "__main__":
    main()
