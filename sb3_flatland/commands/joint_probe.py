"""The joint student's decision gate: imitation runs compared on label accuracy, agreement and roll-outs.

Example (the arms of zoo_configs/joint_probe.yml, trained with scripts/train_bc.py --conf zoo_configs/joint_probe.yml)::

    python scripts/joint_probe.py --arm "per-train=logs/probe/bc/per_train_recovering_1" \\
        --arm "joint, edges=logs/probe/bc/joint_edges_recovering_1" --out results/joint_probe

For every arm (a run folder of scripts/train_bc.py; its expert is read from its config.yml) it collects, on the
validation seeds 900+ of each level, the episodes its expert drives and those its best models drive, and reports
(:mod:`sb3_flatland.analysis.imitation_probe`): label accuracy on the expert's states, agreement with the expert on
the student's own states, each learned layer's success with the other layer answered by the expert, and the run's
validation roll-outs (success, deadlocks, cancelled) of its best iteration. Writes OUT.csv and OUT.md (with the command and git revision). Collected shards stay in --work, so a rerun
only collects what is missing.
"""

from __future__ import annotations

import csv
import sys
from pathlib import Path

from sb3_flatland.cli import (
    ArgumentParser, add_speed_profile_option, command_line, fail, key_value_pairs, positive_int, with_speed_profile,
)
from sb3_flatland.training.trajectories import LAYERS

FIELDS = ["arm", "network", "expert", "label_acc_dispatch", "label_acc_routing", "label_acc_all", "agree_dispatch",
          "agree_routing", "agree_all", "agree_success", "dispatch_behind_expert", "routing_behind_expert", "best_iteration",
          "success_rate", "deadlock_rate", "cancelled_rate", "success_L2", "success_L3", "train_s", "git_rev"]


def main(argv: list[str] | None = None) -> int:
    parser = ArgumentParser(prog="joint_probe.py", description="Compare imitation runs (the joint student's decision gate).")
    parser.add_argument("--arm", action="append", required=True, metavar="NAME=RUN_DIR", help="an imitation run folder (repeatable)")
    parser.add_argument("--levels", nargs="+", default=["2", "3"], help="levels of the probe episodes (default 2 3)")
    parser.add_argument("--seeds", type=positive_int, default=10, help="validation seeds per level, 900, 901, ... (default 10)")
    add_speed_profile_option(parser)
    parser.add_argument("--workers", type=positive_int, default=2)
    parser.add_argument("--work", default="logs/probe/agreement", help="where the probe episodes are collected")
    parser.add_argument("--out", default="results/joint_probe", help="output prefix (OUT.csv, OUT.md)")
    parser.add_argument("--no-progress", action="store_true")
    args = parser.parse_args(argv)
    arms = key_value_pairs(parser.prog, "--arm", args.arm, "NAME=RUN_DIR")

    import numpy as np
    import yaml

    from sb3_flatland.analysis.imitation_probe import Student, accuracy, probe_tasks, probe_work, rollout
    from sb3_flatland.cli import level_option
    from sb3_flatland.errors import Sb3FlatlandError
    from sb3_flatland.evaluation import evaluate
    from sb3_flatland.reporting import git_revision, provenance
    from sb3_flatland.levels import validation_seeds
    from sb3_flatland.training.trajectories import collect

    levels = level_option(parser.prog, args.levels)

    levels = with_speed_profile(parser.prog, levels, args.speed_profile)
    seeds = validation_seeds(args.seeds)
    rows = []
    try:
        students = {name: Student.from_run(name, run) for name, run in arms.items()}
        for name, student in students.items():
            section = yaml.safe_load((student.run_dir / "config.yml").read_text())["section"]
            expert = section["expert"]
            work = probe_work(Path(args.work) / student.run_dir.name, student.probe_key(expert, levels, seeds))
            measured = {}
            for driven_by in ("expert", "student"):
                tasks = probe_tasks(student, expert, levels, seeds, driven_by, mapf_layout=section.get("mapf_layout", "look_through"))
                collect(tasks, work / driven_by, workers=args.workers, progress=not args.no_progress)
                measured[driven_by] = accuracy(student, work / driven_by, predict=driven_by == "expert")
            val = rollout(student.run_dir)
            # Each learned layer alone, the other answered by the arm's expert.
            dispatch = student.layers.get("timestep", student.layers.get("dispatch"))
            routing = student.layers.get("timestep", student.layers.get("routing"))
            behind = {}
            for layer, spec in (("dispatch", f"{dispatch}+{expert}"), ("routing", f"{expert}+{routing}")):
                recs = evaluate([spec], levels, seeds, work / f"behind_expert_{layer}.csv", workers=args.workers,
                                progress=not args.no_progress)
                mine = [r for r in recs if int(r["level"]) in levels and r["seed"] in seeds]
                behind[layer] = float(np.mean([r["success_rate"] for r in mine]))
            with (student.run_dir / "curve.csv").open(newline="") as f:
                train_s = sum(float(r["collect_s"]) + float(r["bc_s"]) + float(r["validate_s"]) for r in csv.DictReader(f))
            if student.joint:
                net = section.get("networks", {}).get("timestep", {}).get("policy_kwargs", {})
                network = "joint, conflict-graph edges" if net.get("use_edges", True) else "joint, attention only"
            else:
                network = "per-train (MADS + MAPF)"
            from sb3_flatland.training.trajectories import read_shard

            own = [read_shard(p)[1]["metrics"]["success_rate"] for p in sorted((work / "student").glob("*.npz"))]
            rows.append({
                "arm": name, "network": network, "expert": expert,
                **{f"label_acc_{k}": measured["expert"][k] for k in (*LAYERS, "all")},
                **{f"agree_{k}": measured["student"][k] for k in (*LAYERS, "all")},
                "agree_success": float(np.mean(own)), "dispatch_behind_expert": behind["dispatch"],
                "routing_behind_expert": behind["routing"], "best_iteration": val["iteration"],
                **{k: val.get(k, float("nan")) for k in ("success_rate", "deadlock_rate", "cancelled_rate", "success_L2", "success_L3")},
                "train_s": round(train_s), "git_rev": git_revision(),
            })
            print(f"{name}: label accuracy {rows[-1]['label_acc_all']:.3f}, agreement {rows[-1]['agree_all']:.3f}, "
                  f"validation success {rows[-1]['success_rate']:.3f}")
    except Sb3FlatlandError as exc:
        fail(parser.prog, str(exc))
    except (FileNotFoundError, KeyError, IndexError, ValueError, yaml.YAMLError) as exc:
        fail(parser.prog, f"a run folder is incomplete or unreadable: {exc}")

    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    with out.with_suffix(".csv").open("w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=FIELDS)
        w.writeheader()
        w.writerows(rows)
    head = ["arm", "network", "labels from", "label accuracy: dispatch / routing / all", "agreement on own states: dispatch / routing / all",
            "success (probe episodes)", "its dispatcher behind the expert's routing", "its router behind the expert's dispatching",
            "validation success (L2 / L3)", "deadlocks", "cancelled", "best iteration", "train s"]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for r in rows:
        lines.append("| " + " | ".join([
            r["arm"], r["network"], f"`{r['expert']}`",
            " / ".join(f"{r[f'label_acc_{k}']:.3f}" for k in (*LAYERS, "all")),
            " / ".join(f"{r[f'agree_{k}']:.3f}" for k in (*LAYERS, "all")),
            f"{r['agree_success']:.3f}", f"{r['dispatch_behind_expert']:.3f}", f"{r['routing_behind_expert']:.3f}",
            f"{r['success_rate']:.3f} ({r['success_L2']:.3f} / {r['success_L3']:.3f})",
            f"{r['deadlock_rate']:.3f}", f"{r['cancelled_rate']:.3f}", str(r["best_iteration"]), str(r["train_s"]),
        ]) + " |")
    out.with_suffix(".md").write_text(
        "# The joint student's decision gate\n\n"
        f"Label accuracy: the best models' answers against the expert's labels in episodes the expert drives; agreement: the "
        f"same in episodes the student drives (levels {', '.join(map(str, levels))}, validation seeds {seeds[0]}-{seeds[-1]}; "
        "decisions with one allowed action do not count); the success of those student-driven episodes; the success of each "
        "learned layer alone, the other answered by the arm's expert, on the same seeds; and the run's own validation "
        "roll-outs of its best iteration (its config's validation seeds 900+).\n\n" + "\n".join(lines) + "\n\n"
        + provenance(command_line(__file__, argv)) + "\n")
    print(out.with_suffix(".md").read_text())
    return 0


if __name__ == "__main__":
    sys.exit(main())
