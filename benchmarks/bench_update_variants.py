"""What else was tried to speed up a DQN update on the CPU (issue 15), one table, same run.

A bare Double DQN update of the paper network (batch 64, 1 thread, no replay buffer, fused Adam
unless noted): online forward with grad, online and target forward without, smooth-L1 loss,
backward, clip, Adam. Each variant changes one thing against ``bf16 (library)``, the network's
own bf16 path (:func:`~sdqn_torchrl.modules.low_precision.run_low_precision`). Rates are updates/s of
process CPU time, best of ``--rounds`` rounds of ``--updates`` updates (the machine is shared).

Run: ``python benchmarks/bench_update_variants.py`` (``--compile`` adds ``torch.compile``, which
needs a C++ compiler and takes tens of seconds to compile; ``--out FILE`` writes markdown).
"""

from __future__ import annotations

import argparse
import copy
import datetime
import time
from pathlib import Path

import torch
from _common import load_average
from torch import nn

from sdqn_torchrl.modules import PaperQNet

B = 64


def make(precision: str, channels_last: bool = True, inplace: bool = False, weights: bool = True):
    torch.manual_seed(0)
    net = PaperQNet(5, 4)
    if inplace:
        for layer in net.net:
            if isinstance(layer, nn.ReLU):
                layer.inplace = True
    if channels_last:
        net.channels_last_(weights=weights)
    net.set_precision(precision)
    target = copy.deepcopy(net)
    for p in target.parameters():
        p.requires_grad_(False)
    return net, target


class Bench:
    def __init__(self, fused_adam: bool = True):
        g = torch.Generator().manual_seed(0)
        self.x = torch.rand(B, 5, 16, 16, generator=g) < 0.01
        self.xn = torch.rand(B, 5, 16, 16, generator=g) < 0.01
        self.a = torch.randint(4, (B,), generator=g)
        self.fused = fused_adam

    def finish(self, net, opt, q, qn, qt):
        y = qt.gather(1, qn.argmax(1, keepdim=True)).squeeze(1)
        loss = nn.functional.smooth_l1_loss(q.gather(1, self.a[:, None]).squeeze(1), y)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        nn.utils.clip_grad_norm_(net.parameters(), 10.0)
        opt.step()

    def three_passes(self, net, target, opt, fnet=None, ftarget=None):
        fnet = net if fnet is None else fnet
        ftarget = target if ftarget is None else ftarget
        q = fnet(self.x)
        with torch.no_grad():
            qn, qt = fnet(self.xn), ftarget(self.xn)
        self.finish(net, opt, q, qn, qt)

    def cat_online(self, net, target, opt):
        # one online forward over cat(obs, next_obs) with grad instead of two
        qq = net(torch.cat([self.x, self.xn]))
        with torch.no_grad():
            qt = target(self.xn)
        self.finish(net, opt, qq[:B], qq[B:].detach(), qt)

    def autocast_region(self, net, target, opt):
        # the autocast of issue 15's first version, one region around all three passes (its
        # weight-cast cache then serves the online passes)
        with torch.autocast("cpu", dtype=torch.bfloat16):
            q = net.net(net._flatten_input(self.x)[0]).float()
            with torch.no_grad():
                qn = net.net(net._flatten_input(self.xn)[0]).float()
                qt = target.net(target._flatten_input(self.xn)[0]).float()
        self.finish(net, opt, q, qn, qt)

    def autocast_per_pass(self, net, target, opt):
        # issue 15's first version: autocast entered by every forward pass
        def fwd(m, x):
            with torch.autocast("cpu", dtype=torch.bfloat16):
                return m.net(m._flatten_input(x)[0]).float()

        q = fwd(net, self.x)
        with torch.no_grad():
            qn, qt = fwd(net, self.xn), fwd(target, self.xn)
        self.finish(net, opt, q, qn, qt)


def rate(step, args, rounds: int, n: int) -> float:
    for _ in range(3):
        step(*args)
    best = 0.0
    for _ in range(rounds):
        t0 = time.process_time()
        for _ in range(n):
            step(*args)
        best = max(best, n / (time.process_time() - t0))
    return best


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--updates", type=int, default=30)
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--compile", action="store_true")
    parser.add_argument("--out", type=Path, default=None)
    args = parser.parse_args()
    torch.set_num_threads(1)
    bench = Bench()

    def adam(net, fused=True):
        return torch.optim.Adam(net.parameters(), lr=1e-4, fused=fused or None)

    variants = {}

    def add(name, step, precision="bf16", fused=True, **kw):
        net, target = make(precision, **kw)
        variants[name] = (step, (net, target, adam(net, fused)))

    add("fp32, contiguous, for-loop Adam (before issue 15)", bench.three_passes, "fp32", False,
        channels_last=False)  # fmt: skip
    add("fp32, channels_last", bench.three_passes, "fp32")
    add("bf16 autocast per pass (issue 15 v1), for-loop Adam", bench.autocast_per_pass, fused=False)
    add("bf16 autocast per pass (issue 15 v1)", bench.autocast_per_pass)
    add("bf16 autocast, one region over the 3 passes", bench.autocast_region)
    add("bf16 autocast + in-place ReLU", bench.autocast_per_pass, inplace=True)
    add("bf16 (library: weights cast per call, conv+ReLU fused)", bench.three_passes)
    add("bf16 (library), contiguous fp32 weights (distributed)", bench.three_passes, weights=False)
    add("bf16 (library), one online forward over cat(obs, next_obs)", bench.cat_online)
    torch.backends.mkldnn.conv.fp32_precision = "none"
    results = {}
    for name, (step, objs) in variants.items():
        results[name] = rate(step, objs, args.rounds, args.updates)
    # oneDNN's implicit bf16 for fp32 tensors (no casts in Python at all)
    net, target = make("fp32")
    torch.backends.mkldnn.conv.fp32_precision = "bf16"
    try:
        results["fp32 tensors, oneDNN conv fp32_precision=bf16"] = rate(
            bench.three_passes, (net, target, adam(net)), args.rounds, args.updates
        )
    finally:
        torch.backends.mkldnn.conv.fp32_precision = "none"
    compile_note = ""
    if args.compile:
        net, target = make("bf16")
        opt = adam(net)
        w0, c0 = time.perf_counter(), time.process_time()
        cnet, ctarget = torch.compile(net), torch.compile(target)
        bench.three_passes(net, target, opt, cnet, ctarget)
        compile_note = (
            f"torch.compile: first update (compilation) {time.perf_counter() - w0:.1f} s wall, "
            f"{time.process_time() - c0:.1f} s CPU."
        )
        results["bf16 (library) + torch.compile (inductor)"] = rate(
            bench.three_passes, (net, target, opt, cnet, ctarget), args.rounds, args.updates
        )
    # one no-grad forward pass at batch 64 (what collection and two of the three update passes
    # run): autocast, the library's explicit casts without and with the conv+ReLU fusion
    import sdqn_torchrl.modules.low_precision as low_precision

    net, _ = make("bf16")
    x = bench.x

    def autocast_forward():
        with torch.no_grad(), torch.autocast("cpu", dtype=torch.bfloat16):
            net.net(net._flatten_input(x)[0])

    def library_forward():
        with torch.no_grad():
            net(x)

    forward = {}
    fused = low_precision._FUSED
    for name, fn, op in [
        ("bf16 autocast", autocast_forward, fused),
        ("bf16 explicit weight casts, no fusion", library_forward, None),
        ("bf16 explicit weight casts + oneDNN conv+ReLU (library)", library_forward, fused),
    ]:
        low_precision._FUSED = op
        try:
            ms = 1e3 / rate(fn, (), args.rounds, 5 * args.updates)
        finally:
            low_precision._FUSED = fused
        forward[name] = ms
    base = results["fp32, channels_last"]
    before = results["fp32, contiguous, for-loop Adam (before issue 15)"]
    lines = [
        "# DQN update variants (issue 15): updates/s, CPU time, batch 64, 1 thread",
        "",
        f"Command: `python benchmarks/bench_update_variants.py"
        f"{' --compile' if args.compile else ''}` ({datetime.date.today()}, torch "
        f"{torch.__version__}, load average at start: {load_average()}). Bare update (no "
        "replay buffer, no torchrl loss module); best of "
        f"{args.rounds} rounds of {args.updates} updates. {compile_note}",
        "",
        "| variant | updates/s | x fp32 channels_last | x before issue 15 |",
        "|---|---|---|---|",
    ]
    for name, r in results.items():
        lines.append(f"| {name} | {r:.1f} | {r / base:.2f} | {r / before:.2f} |")
    lines += [
        "",
        "One forward pass without grad at batch 64 (CPU ms):",
        "",
        "| forward | ms |",
        "|---|---|",
    ]
    lines += [f"| {name} | {ms:.2f} |" for name, ms in forward.items()]
    text = "\n".join(lines) + "\n"
    print(text)
    if args.out is not None:
        args.out.write_text(text)


if __name__ == "__main__":
    main()
