"""One physics step of arm4 at batch B: forward and gradient time per linalg variant.

    python eval/step_probe.py KINDS B LIMIT

KINDS: comma-separated of xla, fused, fused_batch_last; B: examples (e.g. 81920 = 80 pairs x
1024); LIMIT: seconds after which no further kind is started. The gradient is that of a sum of
sines of the step's outputs; xla and fused are rematerialised (jax.checkpoint) as in training,
fused_batch_last recomputes by construction. Each time is the min / median of 18 calls after 2
warm-up calls, compiled ahead of time. Writes $OUT/step_probe.json (else /tmp/step_probe.json).
"""

import json
import os
import sys
import time

import jax
import jax.numpy as jnp
import numpy as np

from mjcomm.arm import load_arm, physics_step_fn
from mjcomm.linalg import with_linalg


def main(kinds: list[str], batch: int, limit_s: float) -> dict:
    t0 = time.time()
    arm = load_arm("arm4")
    d0 = arm.init_data()
    physics = physics_step_fn(arm, d0)
    fns = {
        "xla": jax.checkpoint(physics),
        "fused": jax.checkpoint(with_linalg(physics, "fused")),
        "fused_batch_last": with_linalg(physics, "fused_batch_last"),
    }
    k = jax.random.split(jax.random.PRNGKey(0), 3)
    noise = 0.1 * jax.random.normal(k[0], (batch, arm.nq))
    qpos = jnp.broadcast_to(d0.qpos, (batch, arm.nq)) + noise
    qvel = jax.random.normal(k[1], (batch, arm.nv))
    ctrl = jax.random.normal(k[2], (batch, arm.nu))

    def loss(f, qpos, qvel, ctrl):
        out = jax.vmap(f)(qpos, qvel, ctrl)
        return sum(jnp.sum(jnp.sin(o * (i + 1))) for i, o in enumerate(out))

    out = {
        "device": str(jax.devices()[0].device_kind),
        "batch": batch,
        "jax": jax.__version__,
        "commit": os.environ.get("MJCOMM_COMMIT"),
        "results": {},
    }
    for name in kinds:
        if time.time() - t0 > limit_s:
            print("skip", name)
            continue
        f = fns[name]
        fwd = jax.jit(jax.vmap(f))
        grad = jax.jit(jax.grad(lambda *a, f=f: loss(f, *a), argnums=(0, 1, 2)))
        t = time.time()
        fc = fwd.lower(qpos, qvel, ctrl).compile()
        cf = time.time() - t
        t = time.time()
        gc = grad.lower(qpos, qvel, ctrl).compile()
        cg = time.time() - t
        tf, tg = [], []
        for _ in range(20):
            t = time.perf_counter()
            jax.block_until_ready(fc(qpos, qvel, ctrl))
            tf.append(time.perf_counter() - t)
            t = time.perf_counter()
            jax.block_until_ready(gc(qpos, qvel, ctrl))
            tg.append(time.perf_counter() - t)
        r = {
            "forward_compile_s": cf,
            "grad_compile_s": cg,
            "forward_ms_min": min(tf[2:]) * 1e3,
            "forward_ms_median": float(np.median(tf[2:])) * 1e3,
            "grad_ms_min": min(tg[2:]) * 1e3,
            "grad_ms_median": float(np.median(tg[2:])) * 1e3,
        }
        out["results"][name] = r
        rounded = {k: round(v, 2) for k, v in r.items()}
        print(name, rounded, f"at {time.time() - t0:.0f}s", flush=True)
        with open(os.environ.get("OUT", "/tmp") + "/step_probe.json", "w") as fh:
            json.dump(out, fh, indent=1)
    return out


if __name__ == "__main__":
    main(sys.argv[1].split(","), int(sys.argv[2]), float(sys.argv[3]))
