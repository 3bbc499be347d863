"""Psychometric curves from real runs: the CNN, the IPE observer and the analytic judge, one figure each.

Two steps. ``subset`` writes a small dataset folder holding the first N test scenes per group of
a dataset (the index rows and a card, no pictures: the baselines read only the geometry), so the
IPE observer, which simulates K noisy copies of every tower, fits a CPU budget. ``figures``
joins each judge's predictions to the dataset's margins by scene id and draws one figure per
judge (docs/results.md, Psychometric curves):

    python benchmarks/measure_psychometric.py subset --data /tmp/ps/data --per-group 20 --out /tmp/psy/sub
    teeter baseline analytic --data /tmp/ps/data --out /tmp/psy/analytic.json --workers 1
    teeter baseline ipe --data /tmp/psy/sub --noise 0.01 --samples 9 --out /tmp/psy/ipe.json --workers 1
    python benchmarks/measure_psychometric.py figures --data /tmp/ps/data \\
        --cnn /tmp/ps/exp/general/runs/all/predictions.csv --baseline /tmp/psy/analytic.json \\
        --baseline /tmp/psy/ipe.json --out docs/figures/psychometric
"""

from __future__ import annotations

import argparse
import io
import json
from pathlib import Path

import pandas as pd

from teeter.base.files import atomic_write, checksum
from teeter.data.dataset import load_card, load_index
from teeter.judge import psychometric
from teeter.judge.scoring import read_predictions


def subset(data: str, per_group: int, out: Path) -> None:
    import pyarrow as pa
    import pyarrow.parquet as pq

    df = load_index(data)
    test = df[df["split"] == "test"].sort_values(["candidate"], kind="stable")
    part = test.groupby("group", sort=False).head(per_group)
    part = part.set_index("group").loc[list(dict.fromkeys(df["group"]))].reset_index()[df.columns]
    out.mkdir(parents=True, exist_ok=False)
    buf = io.BytesIO()
    pq.write_table(pa.Table.from_pandas(part, preserve_index=False), buf)
    atomic_write(out / "index.parquet", buf.getvalue())
    card = load_card(data)
    card["name"] = out.name
    card["subset_of"] = {"data": data, "per_group": per_group, "split": "test", "pictures": "none"}
    card["counts"] = {"scenes": len(part), "stable": int(part["stable"].sum()), "train": 0, "test": len(part)}
    card["checksums"] = {"index.parquet": checksum(out / "index.parquet")}
    atomic_write(out / "dataset.json", (json.dumps(card, indent=2) + "\n").encode())
    print(f"{len(part)} test scenes ({per_group} per group) -> {out}")


def figures(data: str, cnn: list[str], baselines: list[str], out: Path) -> None:
    index = load_index(data)
    out.mkdir(parents=True, exist_ok=True)
    summary = {}
    families: list[tuple[str, str, pd.DataFrame]] = []
    for path in cnn:
        preds, found = read_predictions(path)
        families.append(("cnn", f"CNN ({found.parent.parent.parent.name}/{found.parent.name})", preds))
    for path in baselines:
        result = json.loads(Path(path).read_text())
        name = result["parameters"]["method"]
        families.append((name, result["model"], pd.DataFrame(result["predictions"])))
    for name, label, preds in families:
        table = psychometric.curve_of(psychometric.join(preds, index))
        png = psychometric.plot({label: table}, out / f"{name}.png", f"{label}, test scenes of {data}")
        summary[name] = {"label": label, "curve": psychometric.records(table)}
        print(png)
        print(table.round(3).to_string(index=False))
    atomic_write(out / "curves.json", (json.dumps(summary, indent=1) + "\n").encode())


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    sub = ap.add_subparsers(dest="step", required=True)
    s = sub.add_parser("subset")
    s.add_argument("--data", required=True)
    s.add_argument("--per-group", type=int, required=True)
    s.add_argument("--out", type=Path, required=True)
    f = sub.add_parser("figures")
    f.add_argument("--data", required=True)
    f.add_argument("--cnn", action="append", default=[], help="a run folder or predictions file")
    f.add_argument("--baseline", action="append", default=[], help="teeter baseline --out JSON")
    f.add_argument("--out", type=Path, required=True)
    args = ap.parse_args()
    if args.step == "subset":
        subset(args.data, args.per_group, args.out)
    else:
        figures(args.data, args.cnn, args.baseline, args.out)


if __name__ == "__main__":
    main()
