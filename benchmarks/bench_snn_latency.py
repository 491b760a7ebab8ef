"""Per-decision latency of a trained student Q-network as an ANN and as its spiking version.

Both run on this CPU with the same settings: ``torch.inference_mode``, channels-last tensors, the
same number of threads. The network is a **trained** bias-free student (``--student``, default the
1-AGV student ``results/snn_1agv_v8/student.pt``) and the inputs are **visited states** from a
trajectory dataset (``--states``, default the committed fixture
``benchmarks/fixtures/snn_1agv_states.pt``: 512 held-out states of the guided 1-AGV teacher,
written by ``benchmarks/make_state_fixture.py``); batches larger than the fixture repeat it.
Spike activity matters for an SNN's cost on a chip, so the table reports spikes and synaptic
operations per decision on those states next to the latency (sinabs hooks,
:func:`sdqn_torchrl.export.energy_report`).

The SNN is :class:`~sdqn_torchrl.snn.SpikingQNet` (fast engine: first layer computed
once, in-place IF updates, cache-sized chunks); the sinabs engine (plain ``sinabs.from_model``
network over ``B*T`` frames) is timed for reference. The ANN is timed both as one batch and in
the SNN's chunk size, and the ratio is reported against each (the bar uses the faster ANN).
Rounds interleave all configurations so that load from other users of the machine hits them
alike; the table gives the median and the best round.

Run: ``python benchmarks/bench_snn_latency.py`` (``--help``; ``--quick`` for a smoke run).
The issue's bar: SNN (T=4) / ANN latency <= 4.5 on the same device (the paper: 18.6 on a GPU).
Writes ``results/snn_latency.md``.
"""

from __future__ import annotations

import argparse
import datetime
import os
import platform
import statistics
import sys
import time
from collections.abc import Callable
from pathlib import Path

import torch

from sdqn_torchrl.modules.qnet import PaperQNet
from sdqn_torchrl.snn import SpikingQNet

BAR = 4.5
HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))
from make_state_fixture import load_state_fixture  # noqa: E402


def load_student(path: Path) -> PaperQNet:
    """A trained ``PaperQNet`` from a ``student.pt`` (or ``policy.pt``) written by the pipeline."""
    payload = torch.load(path, map_location="cpu", weights_only=True)
    arch = payload["architecture"]
    if arch.get("class") != "PaperQNet":
        raise SystemExit(f"{path}: expected a PaperQNet file, got {arch.get('class')!r}")
    net = PaperQNet(arch["in_channels"], arch["num_actions"], arch["grid_shape"], bias=arch["bias"])
    net.load_state_dict(payload["state_dict"])
    return net.eval()


def observations(states: torch.Tensor, n: int) -> torch.Tensor:
    """``n`` decisions from the dataset states (repeated when ``n`` exceeds them)."""
    reps = -(-n // len(states))
    x = states.repeat(reps, 1, 1, 1)[:n].float()
    return x.contiguous(memory_format=torch.channels_last)


def chunked(net: torch.nn.Module, x: torch.Tensor, size: int) -> torch.Tensor:
    return torch.cat([net(part) for part in x.split(size)]) if x.shape[0] > size else net(x)


def time_call(fn: Callable[[], object], calls: int) -> float:
    start = time.perf_counter()
    for _ in range(calls):
        fn()
    return (time.perf_counter() - start) / calls


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--batch-sizes", type=int, nargs="+", default=[1, 1024])
    parser.add_argument("--timesteps", type=int, default=4)
    parser.add_argument("--k", type=float, default=7.0, help="first-layer scale")
    parser.add_argument("--spike-mode", default="multi", choices=["multi", "single"])
    parser.add_argument("--chunk-size", type=int, default=64)
    parser.add_argument("--threads", type=int, nargs="+", default=[2])
    parser.add_argument("--rounds", type=int, default=7)
    parser.add_argument("--small-batch-calls", type=int, default=100)
    parser.add_argument("--no-sinabs", action="store_true", help="skip the sinabs-engine rows")
    parser.add_argument("--quick", action="store_true", help="smoke run (2 rounds, few calls)")
    parser.add_argument("--out", type=Path, default=Path("results/snn_latency.md"))
    parser.add_argument(
        "--student",
        type=Path,
        default=Path("results/snn_1agv_v8/student.pt"),
        help="trained bias-free student (student.pt)",
    )
    parser.add_argument(
        "--states",
        type=Path,
        default=HERE / "fixtures" / "snn_1agv_states.pt",
        help="state fixture written by benchmarks/make_state_fixture.py",
    )
    args = parser.parse_args()
    if args.quick:
        args.rounds, args.small_batch_calls = 2, 10

    torch.manual_seed(0)
    load_start = os.getloadavg()
    ann = load_student(args.student)
    if ann.architecture()["bias"]:
        raise SystemExit(f"{args.student} has biases: pass a distilled (bias-free) student")
    states, fixture_meta = load_state_fixture(args.states)
    if states.shape[1] != ann.architecture()["in_channels"]:
        raise SystemExit(
            f"{args.states} has {states.shape[1]} planes, {args.student} expects "
            f"{ann.architecture()['in_channels']}: use states of the student's own task"
        )
    ann = ann.to(memory_format=torch.channels_last)
    snn = SpikingQNet.from_ann(
        ann,
        timesteps=args.timesteps,
        first_layer_scale=args.k,
        spike_mode=args.spike_mode,
        chunk_size=args.chunk_size,
    )
    snn = snn.eval().to(memory_format=torch.channels_last)
    from sdqn_torchrl.export import energy_report
    from sdqn_torchrl.snn import conversion_stats

    activity = energy_report(ann, snn, states.float(), latency_batch_sizes=())
    agreement = conversion_stats(ann, snn, states.float())

    def run_sinabs(x: torch.Tensor) -> torch.Tensor:
        snn.engine = "sinabs"
        try:
            return snn(x)
        finally:
            snn.engine = "fast"

    configs: dict[str, Callable[[torch.Tensor], torch.Tensor]] = {
        "ANN": ann,
        f"ANN, chunks of {args.chunk_size}": lambda x: chunked(ann, x, args.chunk_size),
        f"SNN T={args.timesteps} (fast engine)": snn,
    }
    if not args.no_sinabs:
        configs[f"SNN T={args.timesteps} (sinabs engine)"] = run_sinabs

    results: dict[tuple[int, int], dict[str, list[float]]] = {}
    checks: dict[int, bool] = {}
    with torch.inference_mode():
        for threads in args.threads:
            torch.set_num_threads(threads)
            for batch in args.batch_sizes:
                x = observations(states, batch)
                calls = args.small_batch_calls if batch <= 16 else 1
                if not args.no_sinabs and batch not in checks:
                    checks[batch] = torch.equal(snn(x).argmax(-1), run_sinabs(x).argmax(-1))
                for fn in configs.values():  # warm-up (oneDNN primitives, allocator)
                    for _ in range(max(3, calls // 5)):
                        fn(x)
                times: dict[str, list[float]] = {name: [] for name in configs}
                for _ in range(args.rounds):
                    for name, fn in configs.items():
                        times[name].append(time_call(lambda fn=fn, x=x: fn(x), calls) / batch)
                results[threads, batch] = times
    load_end = os.getloadavg()

    snn_name = f"SNN T={args.timesteps} (fast engine)"
    lines = [
        "# SNN vs ANN latency per decision (`benchmarks/bench_snn_latency.py`)",
        "",
        f"Trained student `{args.student}` (the paper's Table I network, "
        f"{ann.architecture()['in_channels']} planes, {ann.architecture()['num_actions']} actions, "
        f"bias-free), k = {args.k:g}, T = {args.timesteps}, {args.spike_mode}-spike, spike-count "
        f"readout; inputs: {len(states)} states of `{args.states.name}` "
        f"({fixture_meta.get('description', 'trajectory states')}), repeated to fill a batch. "
        "`torch.inference_mode`, channels-last, "
        f"{args.rounds} interleaved rounds "
        f"({args.small_batch_calls} calls per round at batch 1, 1 call at batch 1024); "
        "per-decision latency = call time / batch.",
        "",
        f"Spike activity per decision on these states (sinabs hooks): "
        f"**{activity.snn_spikes:,.0f} spikes**, {activity.snn_synops:,.0f} synaptic operations "
        f"(ANN: {activity.ann_macs:,.0f} MACs); SNN/student-ANN agreement on them "
        f"{100 * agreement['cr']:.2f}% (ties {100 * agreement['tied_fraction']:.2f}%).",
        "",
        f"Machine: {platform.machine()}, {os.cpu_count()} CPUs ({_cpu_model()}); "
        f"load average {load_start[0]:.2f} at the start, {load_end[0]:.2f} at the end "
        "(the benchmark's own threads count). "
        f"torch {torch.__version__}; {datetime.datetime.now().isoformat(timespec='minutes')}.",
        "",
        "| threads | batch | network | ms / decision (median) | best round | SNN / this (median) |",
        "|---:|---:|---|---:|---:|---:|",
    ]
    verdicts = []
    for (threads, batch), times in results.items():
        snn_median = statistics.median(times[snn_name])
        for name, values in times.items():
            median, best = statistics.median(values), min(values)
            ratio = "" if name.startswith("SNN") else f"{snn_median / median:.2f}"
            lines.append(
                f"| {threads} | {batch} | {name} | {median * 1e3:.4f} | {best * 1e3:.4f} | {ratio} |"
            )
        ann_medians = {n: statistics.median(v) for n, v in times.items() if n.startswith("ANN")}
        fastest = min(ann_medians, key=ann_medians.get)
        ratio = snn_median / ann_medians[fastest]
        best_ratio = min(times[snn_name]) / min(
            min(v) for n, v in times.items() if n in ann_medians
        )
        verdicts.append(
            f"- {threads} thread(s), batch {batch}: SNN / fastest ANN ({fastest}) = **{ratio:.2f}** median, "
            f"{best_ratio:.2f} best rounds: {'meets' if ratio <= BAR else 'misses'} the bar "
            f"(<= {BAR})"
            + (
                f"; fast and sinabs engines choose the same actions: {checks[batch]}"
                if batch in checks
                else ""
            )
            + "."
        )
    lines += ["", *verdicts, ""]
    lines.append(
        "Why not lower: a dense simulation of T steps convolves T spike frames per layer, so "
        "the SNN does ~3.9x the ANN's multiply-accumulates (T=4, first layer once); the rest is "
        "the IF update (about 7 element-wise passes per step and layer)."
    )
    if max(load_start[0], load_end[0]) > (os.cpu_count() or 1) - 0.5:
        lines += [
            "",
            "Load note: the load average exceeded the core count, so other jobs preempted the "
            "worker threads. Multi-threaded timings suffer most (every parallel region waits for "
            "its slowest thread), and the SNN, with hundreds of element-wise ops per chunk against "
            "the ANN's twenty per batch, more than the ANN; the 1-thread rows are the fairer "
            "comparison then. Re-run on an idle machine for the multi-threaded verdict.",
        ]
    text = "\n".join(lines) + "\n"
    print(text)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(text)
    print(f"wrote {args.out}")


def _cpu_model() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown CPU"


if __name__ == "__main__":
    main()
