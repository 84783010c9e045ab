"""What a run logs and where: ``metrics.jsonl`` always, TensorBoard and MLflow when a recipe asks.

Every record has one schema per kind (``train``: the loss and its terms, lr, grad_norm, samples_per_s;
``val``: the validation metrics)::

    {"kind": "train", "step": 10, "epoch": 0.5, "elapsed_s": 12.3, "values": {"loss": 1.9, "lr": 1e-4, ...}}

The step is the x-axis everywhere: TensorBoard and MLflow get the values at their step (and the wall
time), never the step, epoch or elapsed time as scalars of their own.
"""

from __future__ import annotations

import json
import logging
import os
import time
from collections.abc import Iterable
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any, Literal, Protocol

from .._io import atomic_write
from .config import flat_recipe

__all__ = ["MlflowTracker", "Record", "TensorBoardTracker", "Tracker", "open_trackers", "read_log"]

logger = logging.getLogger(__name__)

Kind = Literal["train", "val"]


@dataclass(frozen=True)
class Record:
    """One line of ``metrics.jsonl``."""

    kind: Kind
    step: int
    epoch: float
    elapsed_s: float
    values: dict[str, float]

    def to_json(self) -> str:
        return json.dumps(asdict(self))

    @classmethod
    def from_json(cls, line: str) -> Record:
        """A record from its line; a line of the flat format before the schema (0.x runs) is read too."""
        raw = json.loads(line)
        if "kind" in raw:
            return cls(raw["kind"], int(raw["step"]), float(raw["epoch"]), float(raw["elapsed_s"]), raw["values"])
        axes = {k: raw.pop(k, 0) for k in ("step", "epoch", "elapsed_s")}
        kind = "val" if any(k.startswith("val_") for k in raw) else "train"
        values = {k.removeprefix("val_"): v for k, v in raw.items()}
        return cls(kind, int(axes["step"]), float(axes["epoch"]), float(axes["elapsed_s"]), values)


def read_log(path: str | Path) -> list[Record]:
    """The records of a ``metrics.jsonl`` (or a run folder holding one), skipping a line torn by a kill."""
    path = Path(path)
    path = path / "metrics.jsonl" if path.is_dir() else path
    records = []
    for line in path.read_text().splitlines():
        try:
            records.append(Record.from_json(line))
        except (json.JSONDecodeError, KeyError, TypeError, ValueError):
            continue
    return records


class Tracker(Protocol):
    """Somewhere besides ``metrics.jsonl`` that a run's records go."""

    def log(self, record: Record) -> None: ...

    def close(self) -> None: ...


class TensorBoardTracker:
    """``<out>/tensorboard``: each value as ``<kind>/<name>`` at its step."""

    def __init__(self, out: Path) -> None:
        from torch.utils.tensorboard import SummaryWriter

        self.writer = SummaryWriter(str(out / "tensorboard"))
        self.started = time.time()

    def log(self, record: Record) -> None:
        for name, value in record.values.items():
            self.writer.add_scalar(
                f"{record.kind}/{name}", value, record.step, walltime=self.started + record.elapsed_s
            )
        self.writer.flush()

    def close(self) -> None:
        self.writer.close()


class MlflowTracker:
    """An MLflow run (experiment ``occworlds``) named after the run folder, with the recipe as its
    parameters; a resumed training logs into the same run (its id is kept in ``<out>/mlflow.json``).
    `uri` defaults to a file store at ``<out>/mlruns`` (offline; ``mlflow ui --backend-store-uri`` reads it)."""

    def __init__(self, out: Path, uri: str | None, params: dict[str, Any]) -> None:
        from mlflow.entities import Metric, Param
        from mlflow.tracking import MlflowClient

        if uri is None:
            uri = (out / "mlruns").resolve().as_uri()
            # MLflow 3 keeps the file store only on request; it is the store that needs no server.
            os.environ.setdefault("MLFLOW_ALLOW_FILE_STORE", "true")
        self._metric = Metric
        self.client = MlflowClient(uri)
        state = out / "mlflow.json"
        known = json.loads(state.read_text()) if state.is_file() else {}
        if known.get("uri") == uri:
            self.run_id = known["run_id"]
        else:
            experiment = self.client.get_experiment_by_name("occworlds")
            experiment_id = experiment.experiment_id if experiment else self.client.create_experiment("occworlds")
            self.run_id = self.client.create_run(experiment_id, run_name=out.resolve().name).info.run_id
            atomic_write(state, lambda tmp: tmp.write_text(json.dumps({"uri": uri, "run_id": self.run_id})))
            flat = flat_recipe(params)
            self.client.log_batch(self.run_id, params=[Param(k, str(v)[:6000]) for k, v in flat.items()])
        self.started = time.time()

    def log(self, record: Record) -> None:
        stamp = int((self.started + record.elapsed_s) * 1000)
        metrics = [self._metric(f"{record.kind}/{k}", float(v), stamp, record.step) for k, v in record.values.items()]
        self.client.log_batch(self.run_id, metrics=metrics)

    def close(self) -> None:
        self.client.set_terminated(self.run_id)


_INSTALL = {"tensorboard": "pip install tensorboard", "mlflow": 'pip install "occworlds[mlflow]"'}


def open_trackers(names: Iterable[str], out: Path, params: dict[str, Any], mlflow_uri: str | None) -> list[Tracker]:
    """The trackers `names` asks for; one that is not installed is said in one line and left out."""
    trackers: list[Tracker] = []
    for name in names:
        try:
            if name == "tensorboard":
                trackers.append(TensorBoardTracker(out))
            elif name == "mlflow":
                trackers.append(MlflowTracker(out, mlflow_uri, params))
        except ImportError:
            logger.warning("%s is not installed (%s): logging without it, to metrics.jsonl", name, _INSTALL[name])
    return trackers
