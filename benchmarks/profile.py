"""Where a rollout step's time goes: XLA:CPU kernel times attributed to source lines.

    python -m benchmarks.profile arm|point [--grad] [--steps N] [--top K] [--avoidance A]
                                           [--compile]

Runs one profiled call of a compiled rollout (1024 Gen3 arms x 16 spheres, whole-arm; or
8192 point DMPs x 16 spheres), reads the kernel times from JAX's profiler trace, and
attributes each kernel's time to the source lines of the operations fused into it (in
proportion to their count), forward and backward apart. Prints the top kernels and the top
lines, per step. Profiling adds overhead: read the shares, not the absolute times.

This is how the controller's reverse-mode hot spots were found: reduces over small axes (the
transposes of broadcasts) and pads (the transposes of slices of stacked arrays) that XLA:CPU
runs as slow kernels.

`--compile`: where the compile time goes instead. XLA:CPU compiles each kernel through LLVM,
so its cost follows the kernels' count and size: each kernel is weighed by the lines of the
LLVM IR that XLA emits for it (dumped with `--xla_dump_to`), attributed to source lines the
same way. This found the FK fused into every consumer of the link endpoints in the backward
pass (the barrier in `arm.controller_kinematics`).
"""

from __future__ import annotations

import argparse
import collections
import dataclasses
import glob
import gzip
import json
import os
import re
import sys
import tempfile


def _compiled(kind: str, grad: bool, steps: int, avoidance: str = "safe"):
    import jax
    import jax.numpy as jnp

    import jaxdmp
    from benchmarks.rollouts import arm_scene, point_scene
    from jaxdmp.rollout import rollout_kernel

    dmp = jaxdmp.dmp_params(dim=3, form="hoffmann", dtype=jnp.float32)
    if kind == "arm":
        arm, sc, _ = arm_scene(jaxdmp, 1024, 16)
        gains, dt = jaxdmp.gains(dtype=jnp.float32), 0.01
        cfg = jaxdmp.ControlConfig(avoidance=avoidance)
    else:
        arm, (sc, _) = None, point_scene(jaxdmp, 8192, 16)
        gains = jaxdmp.gains(gamma=jaxdmp.field.GAMMA_PYDMP, dtype=jnp.float32)
        dt, cfg = 0.001, jaxdmp.ControlConfig()

    def loss(gamma, beta, sc):
        g = dataclasses.replace(gains, gamma=gamma, beta=beta)
        tr = rollout_kernel(arm, dmp, g, sc, steps, dt, cfg, None, None)
        return jnp.mean(tr.x[-1] ** 2) + jnp.mean(jax.nn.softplus(-tr.clearance / 0.01))

    fn = jax.value_and_grad(loss, argnums=(0, 1)) if grad else loss
    args = (gains.gamma, gains.beta, sc)
    return jax.jit(fn).lower(*args).compile(), args


def _source_tables(hlo: str):
    """stack_frame_id -> 'file:line' of the innermost frame, from the HLO's tables."""
    head, rest = hlo.split("FunctionNames", 1)
    files = dict(re.findall(r'^(\d+) "([^"]+)"$', head, re.M))
    locs_text, frames_text = rest.split("FileLocations", 1)[1].split("StackFrames", 1)
    locs = {k: (f, line) for k, f, line in re.findall(
        r"^(\d+) \{file_name_id=(\d+) function_name_id=\d+ line=(\d+)", locs_text, re.M)}
    frames = dict(re.findall(r"^(\d+) \{file_location_id=(\d+) parent_frame_id=\d+\}",
                             frames_text, re.M))
    return {k: f"{os.path.basename(files[locs[v][0]])}:{locs[v][1]}" for k, v in frames.items()
            if v in locs and locs[v][0] in files}


def attribute(hlo: str, kernel_us: dict) -> collections.Counter:
    """Kernel times (name -> us) spread over ('fwd'|'bwd', 'file:line') by op counts."""
    where = _source_tables(hlo)
    bodies = {m.group(1): m.group(2) for m in
              re.finditer(r"^(%[\w.\-]+) \(.*?\n(.*?)^\}", hlo, re.S | re.M)}
    lines = {m.group(1): m.group(0) for m in
             re.finditer(r"^\s*(?:ROOT )?%([\w.\-]+) = .*?$", hlo, re.M)}
    out = collections.Counter()
    for name, us in kernel_us.items():
        line = lines.get(name)
        if line is None:
            continue
        callee = re.search(r"calls=(%[\w.\-]+)", line)
        body = bodies.get(callee.group(1), line) if callee else line
        ids = [where[i] for i in re.findall(r"stack_frame_id=(\d+)", body) if i in where]
        direction = "bwd" if "transpose(" in body else "fwd"
        for src, n in collections.Counter(ids).items():
            out[(direction, src)] += us * n / len(ids)
    return out


def ir_sizes(dump_dir: str) -> dict:
    """Kernel name -> lines of its unoptimised LLVM IR, for the dumped module with the most
    kernels (the compiled rollout)."""
    by_module = collections.defaultdict(dict)
    for path in glob.glob(f"{dump_dir}/*_kernel_module.ir-no-opt.ll"):
        module, rest = os.path.basename(path).split(".", 1)[1].split(".", 1)
        with open(path) as f:
            by_module[module][rest.rsplit("_kernel_module", 1)[0]] = sum(1 for _ in f)
    return max(by_module.values(), key=len) if by_module else {}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("kind", choices=("arm", "point"))
    p.add_argument("--grad", action="store_true", help="profile the gradient, not the forward")
    p.add_argument("--steps", type=int, default=50)
    p.add_argument("--top", type=int, default=25)
    p.add_argument("--avoidance", choices=("safe", "push", "ee"), default="safe",
                   help="the arm's controller (ControlConfig.avoidance)")
    p.add_argument("--compile", action="store_true",
                   help="weigh kernels by their LLVM IR size (compile cost), not their time")
    a = p.parse_args(argv)
    if a.compile:
        return _compile_profile(a)
    os.environ["XLA_FLAGS"] = (os.environ.get("XLA_FLAGS", "")
                               + " --xla_cpu_enable_xprof_traceme=true").strip()
    import jax

    compiled, args = _compiled(a.kind, a.grad, a.steps, a.avoidance)
    jax.block_until_ready(compiled(*args))  # warm
    with tempfile.TemporaryDirectory() as d:
        with jax.profiler.trace(d, create_perfetto_trace=True):
            jax.block_until_ready(compiled(*args))
        trace = glob.glob(f"{d}/**/*.trace.json.gz", recursive=True)[0]
        events = json.load(gzip.open(trace))["traceEvents"]
    kernel_us = collections.Counter()
    for e in events:
        if e.get("ph") == "X":
            kernel_us[e["name"]] += e.get("dur", 0)
    hlo = compiled.as_text()
    per = 1.0 / a.steps
    print(f"### top kernels, us per step ({a.kind}, {'gradient' if a.grad else 'forward'})")
    names = set(re.findall(r"^\s*(?:ROOT )?%([\w.\-]+) = ", hlo, re.M))
    # A while loop's span holds its body's kernels: the total counts the kernels alone.
    total = sum(us for k, us in kernel_us.items() if k in names and not k.startswith("while"))
    print(f"{total * per:9.1f}  (every kernel but the while loops' spans)")
    for k, us in [kv for kv in kernel_us.most_common() if kv[0] in names][:a.top]:
        print(f"{us * per:9.1f}  {k}")
    print("### top source lines, us per step")
    for (direction, src), us in attribute(hlo, kernel_us).most_common(a.top):
        print(f"{us * per:9.1f}  {direction} {src}")
    return 0


def _compile_profile(a) -> int:
    import time

    with tempfile.TemporaryDirectory() as d:
        os.environ["XLA_FLAGS"] = (os.environ.get("XLA_FLAGS", "")
                                   + f" --xla_dump_to={d} --xla_dump_hlo_module_re=jit_").strip()
        t = time.perf_counter()
        compiled, _ = _compiled(a.kind, a.grad, a.steps, a.avoidance)
        seconds = time.perf_counter() - t
        sizes = ir_sizes(d)
    lines = attribute(compiled.as_text(), sizes)
    total = sum(sizes.values())
    split = collections.Counter()
    for (direction, _), n in lines.items():
        split[direction] += n
    print(f"### compile cost ({a.kind}, {'gradient' if a.grad else 'forward'}): lowering + "
          f"compilation {seconds:.1f} s, {len(sizes)} kernels, {total} lines of LLVM IR "
          f"(forward {split['fwd']:.0f}, backward {split['bwd']:.0f})")
    print("### top kernels, IR lines")
    for k, n in collections.Counter(sizes).most_common(a.top):
        print(f"{n:9d}  {k}")
    print("### top source lines, IR lines (a custom_vjp's rules count at its call)")
    for (direction, src), n in lines.most_common(a.top):
        print(f"{n:9.0f}  {direction} {src}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
