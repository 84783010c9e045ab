"""The command line shared by the benchmarks of one learned part of a world model (``flow_head.py``,
``agent_forecaster.py``): the model, the data, how many windows."""

from __future__ import annotations

import argparse

from occworlds import from_pretrained
from occworlds.models import WorldModel


def model_with(part: str, doc: str) -> tuple[WorldModel, argparse.Namespace]:
    """Parse ``MODEL [--data D] [--limit N]`` for a benchmark described by `doc`, and load the model, in
    eval mode; exit naming the option to train it with when it lacks `part` (an attribute: ``flow_head``)."""
    name = part.replace("_", " ")
    parser = argparse.ArgumentParser(description=doc, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("model", help=f"a world model trained with a {name} (a folder or a zoo name)")
    parser.add_argument("--data", default="data/synthetic-v1/val")
    parser.add_argument("--limit", type=int, help="the first N windows (default: all)")
    args = parser.parse_args()
    model = from_pretrained(args.model).eval()
    if not isinstance(model, WorldModel):
        raise SystemExit(f"{args.model} is a {type(model).__name__}, not a world model: give a world model's folder.")
    if getattr(model, part) is None:
        raise SystemExit(f"{args.model} has no {name}: train it with model.{part}=true.")
    return model, args
