"""Hydra entry points of the stages after training (thin wrappers over
``training/stages.py`` and ``pipeline/``).

``sdqn-distill``, ``sdqn-convert``, ``sdqn-eval`` and ``sdqn-export`` work on the run directory
given by ``source=`` (a directory written by ``sdqn-train`` or ``sdqn-pipeline``); each stage
writes its artefacts there. The run's ``config.json`` is the base of the stage's configuration
(:func:`~sdqn_torchrl.config.compose_run_config`: the env, encoder, model and evaluation keys
the network was trained with; command-line overrides win, one that contradicts the network is
an error), so the training overrides are never repeated. ``sdqn-pipeline`` runs train ->
collect -> distill -> convert -> evaluate -> export in Hydra's output directory (or continues
``source=<run dir>``: a trained run's config is its base too) and prints the summary table.

Examples::

    sdqn-pipeline experiment=quickstart
    sdqn-convert experiment=guided_1agv source=outputs/guided_1agv/<run> convert.first_layer_scale=5
    sdqn-eval source=outputs/guided_1agv/<run> policy=snn
    sdqn-eval source=outputs/guided_1agv/<run> policy=ann env.num_agvs=4 source_checkpoint=last
"""

from __future__ import annotations

import json
import time
from pathlib import Path

import hydra
from omegaconf import DictConfig

from sdqn_torchrl._io import atomic_write_text
from sdqn_torchrl.apps._hydra import CONFIG_PATH, output_dir, user_errors
from sdqn_torchrl.config import compose_run_config


def _threads(cfg: DictConfig) -> None:
    # threads= must hold for every stage, not only training: on a shared machine torch's
    # default (all cores, spinning OpenMP workers) can be several times slower than 1 thread
    if cfg.threads:
        import torch

        torch.set_num_threads(int(cfg.threads))


def _source(cfg: DictConfig) -> Path:
    _threads(cfg)
    if not cfg.source:
        raise ValueError(
            "source=<run directory> is required: the directory written by sdqn-train or "
            "sdqn-pipeline whose artefacts this stage reads (e.g. outputs/quickstart/<date>)"
        )
    path = Path(cfg.source).resolve()
    if not path.is_dir():
        raise ValueError(f"source={cfg.source!r} is not a directory")
    # before anything is loaded: the network's planes and actions are the run's
    compose_run_config(cfg, path)
    return path


def _print(result) -> None:
    print(json.dumps(result, indent=2, default=str))


@hydra.main(version_base="1.3", config_path=CONFIG_PATH, config_name="config")
@user_errors("sdqn-distill")
def distill_main(cfg: DictConfig) -> None:
    from sdqn_torchrl.training.stages import stage_collect, stage_distill

    run_dir = _source(cfg)
    if not (run_dir / "trajectories").exists():
        _print({"collect": stage_collect(cfg, run_dir)})
    if cfg.distill.enabled:  # distill.enabled=false: collect only
        _print({"distill": stage_distill(cfg, run_dir)})


@hydra.main(version_base="1.3", config_path=CONFIG_PATH, config_name="config")
@user_errors("sdqn-convert")
def convert_main(cfg: DictConfig) -> None:
    from sdqn_torchrl.pipeline import stage_convert

    run_dir = _source(cfg)
    _print(stage_convert(cfg, run_dir))
    table = run_dir / f"conversion{cfg.convert.output_suffix or ''}.md"
    if table.exists():  # no sweep configured (e.g. sweep_scales=[]): snn.json only
        print(table.read_text())


@hydra.main(version_base="1.3", config_path=CONFIG_PATH, config_name="config")
@user_errors("sdqn-eval")
def evaluate_main(cfg: DictConfig) -> None:
    from sdqn_torchrl.pipeline import stage_evaluate, stage_evaluate_shields

    if cfg.eval.shields:  # every policy behind every shield -> shields.json / shields.md
        data = stage_evaluate_shields(
            cfg, _source(cfg), which=(cfg.policy,), shields=tuple(cfg.eval.shields)
        )
        result = {f"{p}/{s}": m for p, by in data["results"].items() for s, m in by.items()}
        _print(
            {k: {kk: vv for kk, vv in v.items() if kk != "jobs_detail"} for k, v in result.items()}
        )
        return
    result = stage_evaluate(cfg, _source(cfg), which=(cfg.policy,))
    _print({k: {kk: vv for kk, vv in v.items() if kk != "jobs_detail"} for k, v in result.items()})


@hydra.main(version_base="1.3", config_path=CONFIG_PATH, config_name="config")
@user_errors("sdqn-export")
def export_main(cfg: DictConfig) -> None:
    from sdqn_torchrl.pipeline import stage_export

    _print(stage_export(cfg, _source(cfg)))


def _minutes(seconds: float) -> str:
    return f"{int(seconds // 60)} min {seconds % 60:.0f} s" if seconds >= 60 else f"{seconds:.0f} s"


def _stage_notes(name: str, result: dict, run_dir: Path) -> str:
    """One line of what a stage achieved (the progress line after it)."""
    if name == "train":
        bc = f", {result.get('bc_updates', 0):,} behaviour-cloning updates" * bool(
            result.get("bc_updates")
        )
        return (
            f"{result.get('frames', 0):,} frames{bc}; last evaluation: completion "
            f"{100 * result.get('completion_degree', float('nan')):.1f}%"
        )
    if name == "collect":
        return f"{result['states']:,} states"
    if name == "distill":
        agreement = result.get("final_agreement", result.get("agreement"))
        return f"held-out agreement {100 * agreement:.2f}%" if agreement is not None else "done"
    if name == "convert":
        return f"CR {100 * result['conversion_rate']:.2f}% on {result['states']:,} held-out states"
    if name == "evaluate":
        return ", ".join(
            f"{k.upper()} completion {100 * v['completion_degree']:.1f}%" for k, v in result.items()
        )
    if name == "export":
        return f"Speck {result['speck_verdict']}"
    return "done"


def headline(cfg: DictConfig, run_dir: Path, seconds: float | None = None) -> str:
    """The newcomer's summary: ANN and SNN completion, CR, Speck verdict, where things are."""
    lines = []
    ev_path = run_dir / "evaluation.json"
    ev = json.loads(ev_path.read_text()) if ev_path.exists() else {}
    jobs = "test" if "test_seed" in cfg.eval else "evaluation"
    lines += [
        f"| policy ({jobs} jobs) | completion degree | jobs finished | action length | "
        "collisions / job |",
        "|---|---|---|---|---|",
    ]
    for key, label in (("ann", "ANN"), ("snn", "SNN")):
        if key not in ev:
            continue
        r = ev[key]
        if r.get("safety_filter"):
            label += f" + safety filter ({cfg.eval.safety_fallback})"
        finished = round(r["finished_fraction"] * r["jobs"])
        length = r["action_length"]
        length = f"{length:.1f}" if length == length else "-"
        lines.append(
            f"| {label} | {100 * r['completion_degree']:.1f}% | {finished}/{r['jobs']} | {length} "
            f"| {r['collisions']:.1f} |"
        )
    lines.append("")
    if (run_dir / "snn.json").exists():
        s = json.loads((run_dir / "snn.json").read_text())
        lines.append(
            f"Conversion rate (ANN vs SNN argmax, T={s['timesteps']}, k={s['first_layer_scale']:g}, "
            f"{s['spike_mode']}-spike, {s['states']:,} held-out states): "
            f"{100 * s['conversion_rate']:.2f}%"
        )
    if (run_dir / "export" / "export.json").exists():
        e = json.loads((run_dir / "export" / "export.json").read_text())
        lines.append(
            f"Speck: {e['speck_verdict']} (8-bit CR {100 * e['cr_discretized']:.2f}%; "
            f"report: {run_dir / 'export' / 'speck_report.md'})"
        )
    figures = [p.name for p in sorted(run_dir.glob("*.png"))]
    lines += [
        f"Artefacts: {run_dir} (policy.pt, student.pt, snn.json, evaluation.json, export/, "
        "pipeline_summary.md)",
        f"Figures: {', '.join(figures) if figures else '-'}",
        # the run directory's config.json supplies the env and the planes
        f"Watch the SNN drive: sdqn-rollout source={run_dir} policy=snn",
    ]
    if seconds is not None:
        lines.append(f"Total time: {_minutes(seconds)}")
    return "\n".join(lines) + "\n"


def _print_now(line: str) -> None:
    print(line, flush=True)


def run_pipeline(cfg: DictConfig, run_dir: Path, log=_print_now) -> str:
    """train -> collect -> distill -> convert -> evaluate -> export; returns :func:`headline`.

    ``log`` gets one progress line when each stage starts and one with its result and time.
    Writes every stage's numbers to ``pipeline_summary.md`` and the headline (with the total
    time) to ``pipeline_headline.md``.
    """
    from sdqn_torchrl import pipeline
    from sdqn_torchrl.apps.train import run_training
    from sdqn_torchrl.training import check_precision_config, stages

    check_precision_config(cfg)  # a precision this CPU cannot run fails now, not mid-pipeline
    started = time.perf_counter()
    plan = []
    if not (run_dir / "policy.pt").exists():
        plan.append(("train", lambda: run_training(cfg, run_dir)))
    plan.append(("collect", lambda: stages.stage_collect(cfg, run_dir)))
    if cfg.distill.enabled:
        plan.append(("distill", lambda: stages.stage_distill(cfg, run_dir)))
    plan.append(("convert", lambda: pipeline.stage_convert(cfg, run_dir)))
    plan.append(("evaluate", lambda: pipeline.stage_evaluate(cfg, run_dir, which=("ann", "snn"))))
    if cfg.export.enabled:
        plan.append(("export", lambda: pipeline.stage_export(cfg, run_dir)))
    for i, (name, fn) in enumerate(plan, 1):
        tag = f"[{i}/{len(plan)}] {name}"
        log(f"{tag} ...")
        t0 = time.perf_counter()
        result = fn()
        note = _stage_notes(name, result or {}, run_dir)
        log(f"{tag}: {note} ({_minutes(time.perf_counter() - t0)})")
    table = pipeline.summary_table(run_dir)
    atomic_write_text(run_dir / "pipeline_summary.md", table)
    summary = headline(cfg, run_dir, time.perf_counter() - started)
    atomic_write_text(run_dir / "pipeline_headline.md", summary)
    return summary


@hydra.main(version_base="1.3", config_path=CONFIG_PATH, config_name="config")
@user_errors("sdqn-pipeline")
def pipeline_main(cfg: DictConfig) -> None:
    _threads(cfg)
    run_dir = Path(cfg.source).resolve() if cfg.source else output_dir()
    if cfg.source and (run_dir / "policy.pt").exists():
        # a trained run continues with its own config; without policy.pt the train stage runs
        # and the command line is the config it records
        compose_run_config(cfg, run_dir)
    summary = run_pipeline(cfg, run_dir)
    print(f"\nrun directory: {run_dir} (every stage's numbers: pipeline_summary.md)\n")
    print(summary)
