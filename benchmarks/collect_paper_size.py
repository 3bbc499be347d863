"""One results file for a paper-size run of the three experiments (Run P, Run C): the cells of
EXP/general, EXP/cross and EXP/intra (as each experiment's results.json holds them), their
training times, the data's card counts, the commands that made it and the code's versions.

    python benchmarks/collect_paper_size.py --data DATA --exp EXP --set-up "..." \
        --command "teeter generate ..." --command "teeter experiment general ..." \
        --json docs/results/paper-size-paper-sampler-cpu.json
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from teeter.base.files import atomic_write
from teeter.data.dataset import load_card


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--data", required=True)
    ap.add_argument("--exp", required=True)
    ap.add_argument("--set-up", required=True)
    ap.add_argument("--command", action="append", default=[])
    ap.add_argument("--json", required=True)
    args = ap.parse_args()
    card = load_card(args.data)
    record = {"set-up": args.set_up, "commands": args.command, "data_card": card["counts"]}
    record["data_parameters"] = {k: card["parameters"][k] for k in ("seed", "split", "sampler", "size")}
    seconds, versions = {}, {}
    for name in ("general", "cross", "intra"):
        res = json.loads((Path(args.exp) / name / "results.json").read_text())
        record[name] = res["cells"]
        if "pooled" in res:
            record[f"{name}_pooled"] = res["pooled"]
        seconds[name] = {run: r["seconds"] for run, r in res["runs"].items()}
        versions[name] = res.get("versions")
    record["train_seconds"] = seconds
    record["versions"] = versions
    atomic_write(Path(args.json), (json.dumps(record, indent=1) + "\n").encode())


if __name__ == "__main__":
    main()
