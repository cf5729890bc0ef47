"""One CSV from jobs/scaling.sh's benchmark JSONs: throughput, speed-up and efficiency per device count.

    python benchmarks/scaling_table.py runs/scaling [--out runs/scaling/scaling.csv]

Reads DIR/{sweep,train}_{total,per}_{N}.json (bench_sweep.py / bench_train.py --out), N devices.
"total" runs keep the whole work fixed (strong scaling), "per" runs the work per device (weak).
Efficiency = throughput / (N x the 1-device throughput of the same bench and mode), in both modes.
"""
import argparse
import json
import re
import sys
from pathlib import Path

NAME = re.compile(r"(sweep|train)_(total|per)_(\d+)\.json$")


def row(bench: str, mode: str, n: int, res: dict) -> dict:
    """The fields of one run that the table keeps."""
    if bench == "sweep":
        s = res["sweep"]
        return {"bench": bench, "mode": mode, "devices": n, "work": s["lanes"], "unit": "closed-loop steps/s",
                "throughput": s["closed_loop_steps_per_s"], "run_s": s["run_s"], "first_call_s": s["first_call_s"],
                "device": res["device"]}
    return {"bench": bench, "mode": mode, "devices": n, "work": res["batch"], "unit": "samples/s",
            "throughput": res["samples_per_s"], "run_s": res["step_ms"] / 1e3, "first_call_s": res["compile_s"],
            "device": f"{res['device_kind']} x {res['devices']}"}


def table(folder) -> list:
    """Rows sorted by bench, mode and devices, with speed-up and efficiency against the 1-device row."""
    rows = []
    for path in sorted(Path(folder).glob("*.json")):
        m = NAME.search(path.name)
        if m:
            rows.append(row(m[1], m[2], int(m[3]), json.loads(path.read_text())))
    rows.sort(key=lambda r: (r["bench"], r["mode"], r["devices"]))
    base = {(r["bench"], r["mode"]): r["throughput"] for r in rows if r["devices"] == 1}
    for r in rows:
        one = base.get((r["bench"], r["mode"]))
        r["speedup"] = r["throughput"] / one if one else float("nan")
        r["efficiency"] = r["speedup"] / r["devices"]
        r["work_per_device"] = r["work"] / r["devices"]
    return rows


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("folder")
    p.add_argument("--out", default=None, help="CSV path (default: FOLDER/scaling.csv)")
    args = p.parse_args(argv)
    rows = table(args.folder)
    if not rows:
        sys.exit(f"{args.folder}: no {{sweep,train}}_{{total,per}}_N.json files")
    from ptejax.util import io

    io.write_csv(Path(args.out or Path(args.folder) / "scaling.csv"), rows)
    for r in rows:
        print(f"{r['bench']:5s} {r['mode']:5s} {r['devices']:2d} dev  work {r['work']:6d}  "
              f"{r['throughput']:12,.0f} {r['unit']:20s} x{r['speedup']:5.2f}  eff {100 * r['efficiency']:5.1f} %")


if __name__ == "__main__":
    main()
