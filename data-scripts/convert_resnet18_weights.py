#!/usr/bin/env python3
"""Convert torchvision ResNet-18 ImageNet weights into the safetensors file that
`anchorreg-network` imports (`FeatureNetwork::import_torchvision_resnet18`).

Run on a machine that has torch (and torchvision, or a saved state dict):

    python3 convert_resnet18_weights.py --output resnet18_stem.safetensors
    python3 convert_resnet18_weights.py --state-dict resnet18-f37072fd.pth \
        --output resnet18_stem.safetensors

Only the tensors of the stem the network uses are written (conv1, bn1, layer1: 25 tensors),
under torchvision's names; `num_batches_tracked` counters are dropped. The crate prefixes the
names with `backbone.` when importing. The file is written to a temporary file next to the
output and renamed into place.
"""

import argparse
import json
import os
import struct
import sys

import torch

BN_FIELDS = ("weight", "bias", "running_mean", "running_var")


def stem_tensor_names():
    """The torchvision names the network reads, in the network's order."""
    names = ["conv1.weight"] + [f"bn1.{f}" for f in BN_FIELDS]
    for block in range(2):
        for conv, bn in (("conv1", "bn1"), ("conv2", "bn2")):
            names.append(f"layer1.{block}.{conv}.weight")
            names.extend(f"layer1.{block}.{bn}.{f}" for f in BN_FIELDS)
    return names


EXPECTED_SHAPES = {
    "conv1.weight": [64, 3, 7, 7],
    **{f"bn1.{f}": [64] for f in BN_FIELDS},
}
for _block in range(2):
    for _conv, _bn in (("conv1", "bn1"), ("conv2", "bn2")):
        EXPECTED_SHAPES[f"layer1.{_block}.{_conv}.weight"] = [64, 64, 3, 3]
        for _f in BN_FIELDS:
            EXPECTED_SHAPES[f"layer1.{_block}.{_bn}.{_f}"] = [64]


def load_state_dict(path):
    if path is not None:
        state = torch.load(path, map_location="cpu", weights_only=True)
        # Accept both a bare state dict and a checkpoint holding one.
        if "state_dict" in state and isinstance(state["state_dict"], dict):
            state = state["state_dict"]
        # Strip a DataParallel / wrapper prefix.
        return {k.removeprefix("module."): v for k, v in state.items()}
    import torchvision

    weights = torchvision.models.ResNet18_Weights.IMAGENET1K_V1
    return torchvision.models.resnet18(weights=weights).state_dict()


def select_stem(state):
    out = {}
    for name in stem_tensor_names():
        if name not in state:
            sys.exit(f"error: tensor `{name}` is missing from the state dict")
        tensor = state[name].detach().to("cpu", torch.float32).contiguous()
        if list(tensor.shape) != EXPECTED_SHAPES[name]:
            sys.exit(
                f"error: tensor `{name}` has shape {list(tensor.shape)}, "
                f"expected {EXPECTED_SHAPES[name]}"
            )
        if not torch.isfinite(tensor).all():
            sys.exit(f"error: tensor `{name}` holds non-finite values")
        out[name] = tensor
    return out


def safetensors_bytes(tensors, metadata):
    """Serialise float32 tensors in the safetensors layout (8-byte little-endian header
    length, JSON header, raw little-endian data), without the safetensors package."""
    header = {"__metadata__": metadata}
    chunks = []
    offset = 0
    for name, tensor in tensors.items():
        data = bytes(tensor.view(torch.uint8).flatten().tolist())
        if sys.byteorder != "little":
            data = tensor.numpy().astype("<f4").tobytes()
        header[name] = {
            "dtype": "F32",
            "shape": list(tensor.shape),
            "data_offsets": [offset, offset + len(data)],
        }
        chunks.append(data)
        offset += len(data)
    text = json.dumps(header, separators=(",", ":")).encode("utf-8")
    text += b" " * ((8 - len(text) % 8) % 8)
    return struct.pack("<Q", len(text)) + text + b"".join(chunks)


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--output", required=True, help="path ending in .safetensors")
    parser.add_argument(
        "--state-dict",
        default=None,
        help="a saved torchvision ResNet-18 state dict (.pth); default: torchvision's "
        "IMAGENET1K_V1 weights",
    )
    args = parser.parse_args()
    if not args.output.endswith(".safetensors"):
        sys.exit("error: --output must end in .safetensors")

    tensors = select_stem(load_state_dict(args.state_dict))
    source = args.state_dict or "torchvision ResNet18_Weights.IMAGENET1K_V1"
    payload = safetensors_bytes(
        tensors, {"source": os.path.basename(source), "format": "torchvision-resnet18-stem"}
    )
    out_dir = os.path.dirname(os.path.abspath(args.output))
    tmp = os.path.join(out_dir, f".{os.path.basename(args.output)}.{os.getpid()}.tmp")
    with open(tmp, "wb") as f:
        f.write(payload)
    os.replace(tmp, args.output)
    print(f"wrote {len(tensors)} tensors ({len(payload)} bytes) to {args.output}")


if __name__ == "__main__":
    main()
