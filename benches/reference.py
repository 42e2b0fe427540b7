"""The two velocity networks in PyTorch and ONNX Runtime, timed as `benches/networks.rs` times
ours, so `scripts/bench.sh --compare` can put the figures side by side from one run.

The layouts are those of src/nets (method.md sections 3-4); the script checks their trainable
parameter counts against the ones the Rust unit test pins before timing anything. Random weights,
eval mode (BatchNorm on running statistics, dropout off). PyTorch runs eager, as RoNIN's code does;
ONNX Runtime gets the export with every graph optimisation (it folds BatchNorm itself).

    python benches/reference.py --threads 1 [--quick] [--train] [--limit GFLOPS]

(--train: a training step only; --limit: the threads' FMA limit, for the rows' shares of it)
"""

import argparse
import math
import os
import tempfile
import time
import warnings

import torch
from torch import nn

WINDOW = 200
CHANNELS = 6


def conv_bn(cin, cout, k, stride=1):
    return nn.Sequential(
        nn.Conv1d(cin, cout, k, stride=stride, padding=k // 2, bias=False),
        nn.BatchNorm1d(cout),
    )


class BasicBlock(nn.Module):
    def __init__(self, cin, cout, stride):
        super().__init__()
        self.a = conv_bn(cin, cout, 3, stride)
        self.b = conv_bn(cout, cout, 3)
        self.down = conv_bn(cin, cout, 1, stride) if stride != 1 or cin != cout else None

    def forward(self, x):
        identity = x if self.down is None else self.down(x)
        return torch.relu(self.b(torch.relu(self.a(x))) + identity)


def stem():
    return nn.Sequential(conv_bn(CHANNELS, 64, 7, 2), nn.ReLU(), nn.MaxPool1d(3, 2, 1))


class RoninResNet(nn.Module):
    """ResNet18-1D with RoNIN's FCOutputModule head."""

    def __init__(self):
        super().__init__()
        blocks, cin = [], 64
        for i, c in enumerate([64, 128, 256, 512]):
            for b in range(2):
                blocks.append(BasicBlock(cin, c, 2 if i > 0 and b == 0 else 1))
                cin = c
        self.body = nn.Sequential(stem(), *blocks)
        self.transform = conv_bn(512, 128, 1)
        self.fc = nn.Sequential(
            nn.Linear(128 * 7, 512), nn.ReLU(), nn.Dropout(0.5),
            nn.Linear(512, 512), nn.ReLU(), nn.Dropout(0.5),
            nn.Linear(512, 2),
        )

    def forward(self, x):
        return self.fc(self.transform(self.body(x)).flatten(1))


class Bottle2neck(nn.Module):
    """Official Res2Net-50 26w4s bottleneck, 1-D."""

    def __init__(self, cin, planes, stride, stage, base_width=26, scale=4):
        super().__init__()
        self.width = int(math.floor(planes * base_width / 64))
        out = planes * 4
        self.stage = stage
        self.reduce = conv_bn(cin, self.width * scale, 1)
        self.splits = nn.ModuleList(
            [conv_bn(self.width, self.width, 3, stride) for _ in range(scale - 1)]
        )
        self.pool = nn.AvgPool1d(3, stride, 1) if stage else None
        self.expand = conv_bn(self.width * scale, out, 1)
        self.down = conv_bn(cin, out, 1, stride) if stage and (stride != 1 or cin != out) else None

    def forward(self, x):
        identity = x if self.down is None else self.down(x)
        parts = torch.split(torch.relu(self.reduce(x)), self.width, 1)
        outs, carry = [], None
        for conv, part in zip(self.splits, parts[:-1]):
            y = torch.relu(conv(part if self.stage or carry is None else part + carry))
            outs.append(y)
            carry = y
        outs.append(self.pool(parts[-1]) if self.stage else parts[-1])
        return torch.relu(self.expand(torch.cat(outs, 1)) + identity)


class Cbam(nn.Module):
    def __init__(self, c, reduction=16):
        super().__init__()
        self.mlp = nn.Sequential(nn.Linear(c, c // reduction), nn.ReLU(), nn.Linear(c // reduction, c))
        self.spatial = conv_bn(2, 1, 7)

    def forward(self, x):
        gate = torch.sigmoid(self.mlp(x.mean(2)) + self.mlp(x.amax(2))).unsqueeze(2)
        x = x * gate
        pooled = torch.cat([x.amax(1, keepdim=True), x.mean(1, keepdim=True)], 1)
        return x * torch.sigmoid(self.spatial(pooled))


class Res2NetCbam(nn.Module):
    """The paper's network: CBAM between Layer3 and Layer4 (p4) and before the head."""

    def __init__(self):
        super().__init__()
        layers, cin = [], 64
        for i, (planes, n) in enumerate(zip([64, 128, 256, 512], [3, 4, 6, 3])):
            if i == 3:
                layers.append(Cbam(cin))
            for b in range(n):
                layers.append(Bottle2neck(cin, planes, (1 if i == 0 else 2) if b == 0 else 1, b == 0))
                cin = planes * 4
        self.body = nn.Sequential(stem(), *layers, Cbam(cin))
        self.head = nn.Sequential(nn.Dropout(0.5), nn.Linear(cin, 2))

    def forward(self, x):
        return self.head(self.body(x).mean(2))


NETWORKS = [("RoNIN-ResNet", RoninResNet, 4_634_882), ("Res2Net-CBAM", Res2NetCbam, 20_570_578)]


def timed(f, runs):
    f()
    out = []
    for _ in range(runs):
        start = time.perf_counter()
        f()
        out.append(time.perf_counter() - start)
    return sorted(out)


def percentile(s, p):
    return s[round((len(s) - 1) * p)]


def flops_per_window(net):
    """PyTorch's own count of a window's FLOP (2 a multiply-add), as the engine counts."""
    from torch.utils.flop_counter import FlopCounterMode

    with FlopCounterMode(display=False) as counter:
        net(torch.randn(1, CHANNELS, WINDOW))
    return counter.get_total_flops()


def row(name, runtime, threads, single, batch, flops=None, limit=None):
    one, many = 1 / percentile(single, 0.5), 64 / percentile(batch, 0.5)

    def share(windows_per_s):
        return f"{100 * windows_per_s * flops / 1e9 / limit:.0f} %" if limit else "-"

    return (
        f"| {name} | {runtime} | {threads} | {percentile(single, 0.5) * 1e3:.2f} ms | "
        f"{percentile(single, 0.99) * 1e3:.2f} ms | {many:.0f} windows/s | {share(one)} | "
        f"{share(many)} |"
    )


def bench_torch(net, runs, batch_runs):
    x1, x64 = torch.randn(1, CHANNELS, WINDOW), torch.randn(64, CHANNELS, WINDOW)
    with torch.inference_mode():
        return timed(lambda: net(x1), runs), timed(lambda: net(x64), batch_runs)


def bench_ort(net, threads, runs, batch_runs):
    import numpy as np
    import onnxruntime as ort

    # The legacy exporter is the one that takes these models without tracing changes.
    warnings.filterwarnings("ignore", category=DeprecationWarning)
    with tempfile.TemporaryDirectory() as d:
        path = os.path.join(d, "net.onnx")
        torch.onnx.export(
            net, torch.randn(1, CHANNELS, WINDOW), path, dynamo=False, opset_version=17,
            input_names=["x"], output_names=["v"], dynamic_axes={"x": {0: "batch"}, "v": {0: "batch"}},
        )
        opts = ort.SessionOptions()
        opts.intra_op_num_threads = threads
        opts.inter_op_num_threads = 1
        opts.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_ALL
        session = ort.InferenceSession(path, opts, providers=["CPUExecutionProvider"])
    x1 = np.random.randn(1, CHANNELS, WINDOW).astype(np.float32)
    x64 = np.random.randn(64, CHANNELS, WINDOW).astype(np.float32)
    return (
        timed(lambda: session.run(None, {"x": x1}), runs),
        timed(lambda: session.run(None, {"x": x64}), batch_runs),
    )


def bench_train(net, steps):
    """One Adam step on an MSE loss at batch 128, as `train` takes them."""
    net.train()
    opt = torch.optim.Adam(net.parameters(), lr=1e-4)
    x, y = torch.randn(128, CHANNELS, WINDOW), torch.randn(128, 2)

    def step():
        opt.zero_grad()
        nn.functional.mse_loss(net(x), y).backward()
        opt.step()

    return percentile(timed(step, steps), 0.5)


def main():
    p = argparse.ArgumentParser()
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--quick", action="store_true")
    p.add_argument("--train", action="store_true", help="time a training step (batch 128) instead")
    p.add_argument("--limit", type=float, help="the threads' FMA limit, GFLOP/s "
                   "(`cargo bench --bench networks -- limit`), for the rows' shares of it")
    a = p.parse_args()
    torch.set_num_threads(a.threads)
    torch.manual_seed(1)
    runs, batch_runs = (10, 3) if a.quick else (50, 10)
    for name, build, params in NETWORKS:
        net = build().eval()
        counted = sum(t.numel() for t in net.parameters() if t.requires_grad)
        assert counted == params, f"{name}: {counted} trainable parameters, expected {params}"
        torch_name = f"PyTorch {torch.__version__.split('+')[0]}"
        if a.train:
            step = bench_train(net, 2 if a.quick else 5)
            print(f"| {name} | {torch_name} | {a.threads} | {step:.2f} s |", flush=True)
            continue
        flops = flops_per_window(net)
        print(row(name, torch_name, a.threads, *bench_torch(net, runs, batch_runs), flops,
                  a.limit), flush=True)
        import onnxruntime

        print(row(name, f"ONNX Runtime {onnxruntime.__version__}", a.threads,
                  *bench_ort(net, a.threads, runs, batch_runs), flops, a.limit), flush=True)

if __name__ == "__main__":
    main()
