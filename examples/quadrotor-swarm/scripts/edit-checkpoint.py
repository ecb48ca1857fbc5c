#!/usr/bin/env python3
"""Continue a training run under other settings, by editing a copy of its checkpoint.

    python3 edit-checkpoint.py SRC DST --epochs E --lr LR [--scheduler constant|cosine]
                               [--terminal-weight W] [--mode M]

Copies SRC/checkpoint.json and SRC/metrics.csv into DST with the problem's terminal
weight, the gradient mode, the learning rate, the schedule and the epoch count replaced,
keeping the parameters and Adam's moments. Then

    quadrotor-swarm train --resume --out DST --epochs E --lr LR --scheduler S \
        [--constants F] [--mode M] (the other flags of SRC's run)

continues from SRC's weights (`--resume` accepts it because the edited configuration is
the one the flags give). An experiment tool, not a trainer feature: the README's
continuation in α_G and the fine-tuning of the preset were made with it. With
`--scheduler cosine` the period is E and the cosine starts where it is at SRC's epoch.
"""
import argparse
import json
import math
import os
import shutil

MIN_LR = 1e-5  # the preset's cosine floor (`--min-lr` default)

parser = argparse.ArgumentParser()
parser.add_argument("src")
parser.add_argument("dst")
parser.add_argument("--epochs", type=int, required=True)
parser.add_argument("--lr", type=float, required=True)
parser.add_argument("--scheduler", choices=["constant", "cosine"], default="constant")
parser.add_argument("--terminal-weight", type=float)
parser.add_argument("--mode")
args = parser.parse_args()

checkpoint = json.load(open(os.path.join(args.src, "checkpoint.json")))
config = checkpoint["config"]
if args.terminal_weight is not None:
    config["problem"]["constants"]["terminal_weight"] = args.terminal_weight
if args.mode is not None:
    config["gradient"]["mode"] = args.mode
config["training"]["lr"] = args.lr
config["training"]["epochs"] = args.epochs
if args.scheduler == "constant":
    config["training"]["scheduler"] = {"kind": "constant"}
    checkpoint["schedule"] = {"kind": "constant"}
    checkpoint["adam"]["lr"] = args.lr
else:
    epoch = checkpoint["epoch"]
    config["training"]["scheduler"] = {
        "kind": "cosine", "min_lr": MIN_LR, "period": args.epochs, "restart_mult": None,
    }
    checkpoint["schedule"] = {
        "kind": "cosine", "base_lr": args.lr, "min_lr": MIN_LR, "period": args.epochs,
        "restart_mult": None, "last_epoch": epoch,
    }
    cosine = (1 + math.cos(math.pi * epoch / args.epochs)) / 2
    checkpoint["adam"]["lr"] = MIN_LR + (args.lr - MIN_LR) * cosine
os.makedirs(os.path.join(args.dst, "figures"), exist_ok=True)
shutil.copy(os.path.join(args.src, "metrics.csv"), os.path.join(args.dst, "metrics.csv"))
with open(os.path.join(args.dst, "checkpoint.json"), "w") as f:
    json.dump(checkpoint, f)
