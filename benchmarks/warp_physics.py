"""The physics of one env step under MJX's JAX and its Warp implementation, side by side.

    PYTHONPATH=. python benchmarks/warp_physics.py [--tasks FetchPush] [--physics fast reference]
        [--sizes 1536 16384] [--budget 2.0] [--check-worlds 4 --check-steps 10]
        [--push-steps 40] [--warp-box-box primitive ccd]

MuJoCo Warp (``mjx.put_model(m, impl="warp")``, warp-lang installed) runs MJX's physics as
Warp kernels instead of MJX's JAX code. The envs run on it with
``impl="warp"`` (``envs/impl.py``; ``benchmarks/envs.py --impl`` times them); this measures
the physics alone, and its agreement with C MuJoCo, for every task, physics preset and
batch size N, in one process on ``jax.devices()[0]``:
  - the physics of one env step, ``fori_loop(n_substeps, mjx.step)``, batched over N, for
    the port's model under ``impl="jax"`` (what ``benchmarks/envs.py`` calls the raw loop)
    and ``impl="warp"``, both stepped from the same four sets of states the JAX env visited
    under random actions (positions, velocities, mocap targets, controls and the solver's
    warm start copied into each); the ratio is the speed-up; Warp with each box-box collider
    of ``--warp-box-box`` (see :data:`BOX_BOX`);
  - agreement with C MuJoCo (float64) on the same model: ``--check-worlds`` of those states
    stepped ``--check-steps`` env steps by ``mujoco.mj_step`` and by each implementation,
    the largest difference in ``qpos`` and in the object's position (a backend that cannot
    follow the C reference this far is no port of it); for Push and PickAndPlace also one
    env step from states of the scripted controller within its first ``--push-steps`` env
    steps at which the fingers touch the block (:func:`pushing_states`), with how many of
    that step's physics steps C MuJoCo had the block touched in;
  - Warp's contact and constraint buffers, sized from the most contacts / constraint rows C
    MuJoCo met on those steps (x 2, as ``naconmax`` bounds the contacts of all N worlds
    together), and its overflow flags after the timed steps: a case that overflowed is
    marked, not silently timed with contacts dropped;
  - compile times of both batched loops.
Writes ``<out>/warp-physics-<device>.json`` / ``.md`` with the device name, jax / mujoco
versions and the command. Needs warp-lang (``pip install -e ".[warp]"``).
"""

from __future__ import annotations

import argparse
import pathlib
import sys
import time

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parents[1]))  # checkout root

from benchmarks import _common

# Warp's box-box collider: "primitive" is C MuJoCo's, as the envs use it
# (envs.impl.impl_model sets mjDSBL_NATIVECCD; why, there); "ccd" MJX-Warp 3.11's default.
BOX_BOX = ("primitive", "ccd")

# Data fields copied from the JAX env's visited states into C MuJoCo and Warp: the state and
# what the next steps read of the previous one (the constraint solver's warm start).
STATE_FIELDS = ("qpos", "qvel", "mocap_pos", "mocap_quat", "ctrl", "act", "qacc_warmstart")


def _args(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--tasks", nargs="+", default=["FetchPush"])
    p.add_argument("--physics", nargs="+", default=["fast", "reference"])
    p.add_argument("--sizes", nargs="+", type=int, default=[1536, 16384])
    p.add_argument("--budget", type=float, default=2.0, help="timing seconds per case")
    p.add_argument("--check-worlds", type=int, default=4, help="states checked against C")
    p.add_argument("--check-steps", type=int, default=10, help="env steps of that check")
    p.add_argument(
        "--push-steps",
        type=int,
        default=40,
        help="env steps of the scripted push before the second check (Push, PickAndPlace)",
    )
    p.add_argument(
        "--warp-box-box",
        nargs="+",
        choices=BOX_BOX,
        default=["primitive"],
        help="Warp's box-box collider(s) to measure (default primitive: C MuJoCo's; see above)",
    )
    p.add_argument("--out", default=str(_common.REPO_ROOT / "benchmarks" / "results"))
    args = p.parse_args(argv)
    import envs

    known = envs.registered()
    for name in args.tasks:  # every bad value before any compile
        if name not in known:
            p.error(f"--tasks: unknown env {name!r}; registered: {', '.join(known)}")
        if not envs.spec(name).resolve().PHYSICS:
            p.error(f"--tasks: {name} is not an MJX port (no physics presets)")
        for physics in args.physics:
            try:
                envs.make_config(name, physics=physics)
            except ValueError as err:
                p.error(f"--physics {physics!r} for {name}: {err}")
    for flag in ("sizes", "check_worlds", "check_steps", "push_steps"):
        values = getattr(args, flag)
        if min(values if isinstance(values, list) else [values]) < 1:
            p.error(f"--{flag.replace('_', '-')} must be >= 1, got {values}")
    if args.check_worlds > min(args.sizes):
        p.error(f"--check-worlds ({args.check_worlds}) must be <= the smallest of --sizes")
    if not args.budget > 0:
        p.error(f"--budget must be > 0 seconds, got {args.budget}")
    from mujoco.mjx import warp as mjx_warp

    if not mjx_warp.WARP_INSTALLED:
        p.error("MJX's Warp implementation needs warp-lang (pip install warp-lang)")
    return args


def visited_states(env, n: int, steps: int = 4) -> tuple[list[dict], tuple]:
    """``steps`` batches of N states the JAX env visited under uniform random actions, each
    as NumPy arrays of :data:`STATE_FIELDS` with a leading N axis, and ``(state, step)``:
    the batched env state of the first batch and the jitted batched env step (for
    :func:`pushing_states`, which then needs no compile of its own)."""
    import jax
    import numpy as np

    from envs.base import default_batching, over_envs

    batching = default_batching(env)
    reset = jax.jit(over_envs(env.reset, batching))
    step = jax.jit(over_envs(env.step, batching))
    state = reset(jax.random.split(jax.random.key(0), n))
    out, first = [], None
    for i in range(steps):
        a = jax.random.uniform(jax.random.key(i + 1), (n, env.action_size), minval=-1, maxval=1)
        state = step(state, a)
        first = state if first is None else first
        d = state.pipeline_state
        out.append({f: np.asarray(getattr(d, f)) for f in STATE_FIELDS})
    return out, (first, step)


def _c_data(m, states: dict, world: int):
    """A C MuJoCo ``MjData`` holding world ``world`` of ``states`` (:data:`STATE_FIELDS`)."""
    import mujoco

    d = mujoco.MjData(m)
    for f in STATE_FIELDS:
        getattr(d, f)[:] = states[f][world].reshape(getattr(d, f).shape)
    return d


def pushing_states(
    env, name: str, state, step, worlds: int, env_steps: int, touching=None
) -> tuple[dict, list[int | None]]:
    """Contact-rich states (fingers on a moving block) for the second check, where the
    random-action states have the block at rest.

    The batch ``state`` is stepped ``env_steps`` env steps in which the first ``worlds``
    follow the scripted controller (``envs.fetch.scripted``: behind the block, then push it,
    towards a goal 0.12 m / 0.06 m off the block) and the rest hold still (zero actions). It
    is stepped by the JAX env itself (``step``: its action-to-mocap rule, gripper and
    observation), so that the controller sees what it sees in training. The controller has
    the block at its goal after ~20 steps and then taps it (touching it about one env step
    in five): a fixed step count may leave a world's
    fingers off the block. So with
    ``touching`` (a predicate on one world's :data:`STATE_FIELDS`, e.g.
    :func:`object_touches_robot`) each of the first worlds keeps the state of the *last* of
    those steps at which it held.

    Returns:
      ``(states, picked)``: :data:`STATE_FIELDS` as NumPy arrays with a leading N axis (each
      of the first ``worlds`` at its picked step, the rest after the last step), and per
      world of the first ``worlds`` the step picked (``None``: ``touching`` never held, or
      none given; that world's state is the last step's).
    """
    import jax.numpy as jnp
    import numpy as np

    from envs.fetch import scripted

    goal = np.asarray(state.obs["achieved_goal"][:worlds]) + np.array([0.12, 0.06, 0.0])
    zeros = jnp.zeros((state.obs["achieved_goal"].shape[0], env.action_size), jnp.float32)
    kept: list[dict | None] = [None] * worlds
    picked: list[int | None] = [None] * worlds
    for t in range(1, env_steps + 1):
        obs = np.asarray(state.obs["observation"][:worlds])
        a = [
            scripted.policy(name, {"observation": o, "desired_goal": g})
            for o, g in zip(obs, goal, strict=True)
        ]
        state = step(state, zeros.at[:worlds].set(np.clip(np.stack(a), -1.0, 1.0)))
        if touching is not None:
            fields = {f: np.asarray(getattr(state.pipeline_state, f)) for f in STATE_FIELDS}
            for w in range(worlds):
                one = {f: v[w] for f, v in fields.items()}
                if touching(one):
                    kept[w], picked[w] = one, t
    d = state.pipeline_state
    out = {f: np.array(getattr(d, f)) for f in STATE_FIELDS}
    for w, one in enumerate(kept):
        if one is not None:
            for f in STATE_FIELDS:
                out[f][w] = one[f]
    return out, picked


def object_touches_robot(m):
    """``fields -> bool``: whether C MuJoCo's collision detection finds the object (geom
    ``object0``) in contact with the robot (any geom neither the table's nor the world
    body's, i.e. the floor) in one world's :data:`STATE_FIELDS` on model ``m``."""
    import mujoco

    ids = _object_and_table(m)
    if ids is None:
        raise ValueError("object_touches_robot needs geom 'object0' and body 'table0'")

    def touching(fields: dict) -> bool:
        d = _c_data(m, {f: v[None] for f, v in fields.items()}, 0)
        mujoco.mj_forward(m, d)
        return _touches(m, d, *ids)

    return touching


def _object_and_table(m) -> tuple[int, int] | None:
    """``(geom id of object0, body id of table0)``, None where the model lacks either."""
    import mujoco

    obj = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, "object0")
    table = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, "table0")
    return (obj, table) if obj >= 0 and table >= 0 else None


def _touches(m, d, obj: int, table: int) -> bool:
    for c in d.contact[: d.ncon]:
        if obj in (c.geom1, c.geom2):
            other = c.geom2 if c.geom1 == obj else c.geom1
            if m.geom_bodyid[other] not in (0, table):
                return True
    return False


def c_reference(m, states: dict, worlds: int, env_steps: int, substeps: int) -> dict:
    """C MuJoCo (float64) from the first ``worlds`` of ``states``: final ``qpos``, the most
    contacts and constraint rows met at any physics step, and (models with geom ``object0``
    and body ``table0``) per world the physics steps at which the object touched the robot
    (``object_touch_steps``; else None)."""
    import mujoco
    import numpy as np

    ids = _object_and_table(m)
    qpos, ncon, nefc, touch = [], 0, 0, []
    for w in range(worlds):
        d = _c_data(m, states, w)
        touched = 0
        for _ in range(env_steps * substeps):
            mujoco.mj_step(m, d)
            ncon, nefc = max(ncon, d.ncon), max(nefc, d.nefc)
            touched += ids is not None and _touches(m, d, *ids)
        qpos.append(d.qpos.copy())
        touch.append(touched)
    return {
        "qpos": np.stack(qpos),
        "max_ncon": int(ncon),
        "max_nefc": int(nefc),
        "object_touch_steps": touch if ids is not None else None,
    }


def _loop(mx, substeps: int):
    import jax
    from mujoco import mjx

    def env_step_physics(d):
        return jax.lax.fori_loop(0, substeps, lambda _, x: mjx.step(mx, x), d)

    return env_step_physics


def _data_maker(m, impl: str, naconmax: int | None = None, njmax: int | None = None):
    """``fields -> batched mjx.Data`` of ``impl`` holding the given state fields."""
    import jax
    import jax.numpy as jnp
    from mujoco import mjx

    sizes = {"naconmax": naconmax, "njmax": njmax} if impl == "warp" else {}

    @jax.vmap
    def make(fields):  # Warp's Data must be made per world inside the vmap (MJX 3.11)
        d = mjx.make_data(m, impl=impl, **sizes)
        return d.replace(**{f: jnp.asarray(v, getattr(d, f).dtype) for f, v in fields.items()})

    return jax.jit(make)


def bench_case(
    env, visited: list[dict], pushed: dict | None, n: int, args, *, task: str, physics: str
) -> dict:
    """One task, preset and N: both implementations timed and checked (see the module)."""
    import jax
    import numpy as np
    from mujoco import mjx

    from envs import impl as mjx_impl
    from envs.base import default_batching, over_envs

    m, substeps = env.mj_model, env.config.n_substeps
    visited = [{f: v[:n] for f, v in batch.items()} for batch in visited]
    ref = c_reference(m, visited[0], args.check_worlds, args.check_steps, substeps)
    # The second check starts where the scripted controller is pushing the block.
    pushing = None
    if pushed is not None:
        start = {f: v[:n] for f, v in pushed.items()}
        # One env step: pushing is contact-chaotic, and over 10 env steps (CPU) float32
        # rounding grows to 5-8e-2 rad in JAX and Warp alike, which tells them apart no more.
        after = c_reference(m, start, args.check_worlds, 1, substeps)
        pushing = {"start": start, "ref": after}
        for key in ("max_ncon", "max_nefc"):
            ref[key] = max(ref[key], pushing["ref"][key])
    # naconmax bounds the contacts of all N worlds together; njmax the rows of one world.
    naconmax = n * max(2 * ref["max_ncon"], 8)
    njmax = max(2 * ref["max_nefc"], 32)
    impls = {"jax": (env.mjx_model, _data_maker(m, "jax"))}
    for collider in args.warp_box_box:
        mw = mjx_impl.impl_model(m, "warp") if collider == "primitive" else m
        impls[f"warp-{collider}"] = (
            mjx.put_model(mw, impl="warp"),
            _data_maker(mw, "warp", naconmax, njmax),
        )
    out = {"task": task, "physics": physics, "n": n, "n_substeps": substeps,
           "timestep": float(m.opt.timestep), "iterations": int(m.opt.iterations),
           "ls_iterations": int(m.opt.ls_iterations), "naconmax": naconmax, "njmax": njmax,
           "c_max_ncon": ref["max_ncon"], "c_max_nefc": ref["max_nefc"], "impl": {}}  # fmt: skip
    obj = env._object_qadr if getattr(env.task, "has_object", False) else None
    if pushing is not None:  # how far the controller moved each block: that it did push
        before = visited[0]["qpos"][: args.check_worlds, obj : obj + 2]
        moved = pushing["start"]["qpos"][: args.check_worlds, obj : obj + 2] - before
        out["pushing_block_moved_m"] = np.linalg.norm(moved, axis=1).tolist()
        # physics steps of the checked env step at which C had the block touched, per world
        out["pushing_touch_substeps"] = pushing["ref"]["object_touch_steps"]
    for impl, (mx, make) in impls.items():
        datas = [make(v) for v in visited]
        # Warp batches through its own vmap rule; the JAX loop as the envs batch it (lax.map
        # on a CPU, where XLA's constant folding of a vmapped MJX step runs for minutes).
        warp = impl.startswith("warp")
        loop = over_envs(_loop(mx, substeps), "vmap" if warp else default_batching(env))
        t0 = time.perf_counter()
        compiled = jax.jit(loop).lower(datas[0]).compile()
        compile_s = time.perf_counter() - t0
        timing = _common.time_call(
            lambda d, f=compiled: f(d).qpos, [(d,) for d in datas], warmup=2, budget_s=args.budget
        )
        last = compiled(datas[-1])
        overflow = int(np.max(np.asarray(last._impl.overflow))) if warp else 0
        # The check: the same first worlds, --check-steps env steps, against C MuJoCo.
        d = datas[0]
        for _ in range(args.check_steps):
            d = compiled(d)
        qpos = np.asarray(d.qpos)[: args.check_worlds]
        err = np.abs(qpos - ref["qpos"])
        push_err = None
        if pushing is not None:  # the first worlds of a batch of N, the rest held still
            d = compiled(make(pushing["start"]))
            push_err = np.abs(np.asarray(d.qpos)[: args.check_worlds] - pushing["ref"]["qpos"])
        out["impl"][impl] = {
            "compile_s": compile_s,
            "step_time": timing,
            "env_steps_per_s": n / timing["median_s"],
            "physics_steps_per_s": n * substeps / timing["median_s"],
            "overflow": overflow,
            "finite": bool(np.all(np.isfinite(np.asarray(last.qpos)))),
            "max_abs_qpos_vs_c": float(err.max()),
            "max_abs_object_pos_vs_c": None if obj is None
            else float(err[:, obj : obj + 3].max()),
            "pushing_max_abs_qpos_vs_c": None if push_err is None else float(push_err.max()),
            "pushing_max_abs_object_pos_vs_c": None if push_err is None or obj is None
            else float(push_err[:, obj : obj + 3].max()),
        }  # fmt: skip
    for x in out["impl"].values():
        x["vs_jax"] = x["env_steps_per_s"] / out["impl"]["jax"]["env_steps_per_s"]
    out["memory"] = _common.device_memory()
    return out


def render(payload: dict) -> str:
    rows = []
    for r in payload["results"]:
        for impl, x in r["impl"].items():
            flags = [] if x["finite"] else ["non-finite"]
            flags += [f"overflow {x['overflow']:#x}"] if x["overflow"] else []
            rows.append(
                [
                    r["task"],
                    r["physics"],
                    f"{r['n']:,}",
                    impl,
                    f"{x['env_steps_per_s']:,.0f}",
                    f"{x['physics_steps_per_s']:,.0f}",
                    f"{x['vs_jax']:.2f}x",
                    f"{x['max_abs_qpos_vs_c']:.1e}",
                    "-" if x["max_abs_object_pos_vs_c"] is None
                    else f"{x['max_abs_object_pos_vs_c']:.1e}",
                    "-" if x.get("pushing_max_abs_qpos_vs_c") is None
                    else f"{x['pushing_max_abs_qpos_vs_c']:.1e}",
                    "-" if x.get("pushing_max_abs_object_pos_vs_c") is None
                    else f"{x['pushing_max_abs_object_pos_vs_c']:.1e}",
                    f"{x['compile_s']:.1f} s",
                    ", ".join(flags) or "-",
                ]
            )  # fmt: skip
    header = ["task", "physics", "N", "impl", "env steps/s (physics only)", "physics steps/s",
              "vs jax", "max abs qpos vs C", "object pos vs C (m)", "pushing: qpos vs C",
              "pushing: object pos vs C (m)", "compile", "flags"]  # fmt: skip
    first = payload["results"][0] if payload["results"] else {}
    moved = ", ".join(f"{v:.3f}" for v in first.get("pushing_block_moved_m", [])) or "-"
    picked = first.get("pushing_from_step")  # absent from older results files
    touch = first.get("pushing_touch_substeps")
    if picked is None:
        start = f"after {first.get('push_steps', '?')} env steps"
    else:
        start = (
            f"at the last of {first.get('push_steps', '?')} env steps with the block touched "
            f"(step per world: {', '.join('-' if t is None else str(t) for t in picked)})"
        )
    touched = (
        ""
        if touch is None
        else f"; C's physics steps of that env step with the block touched, per world: "
        f"{', '.join(str(t) for t in touch)} of {first.get('n_substeps', '?')}"
    )
    return "\n".join(
        [
            f"# MJX JAX vs Warp: the physics of one env step on {payload['device']['device_kind']}",
            "",
            f"Command: `{payload['command']}`  ",
            f"Versions: {payload['versions']}  ",
            f"Date: {payload['date']}",
            "",
            "`fori_loop(n_substeps, mjx.step)` batched over N, the port's model, stepped from "
            "the same states the JAX env visited under random actions; an env step's logic "
            "(action, observation) is not in it. 'vs C': the largest difference from C MuJoCo "
            f"(float64) after {first.get('check_steps', '?')} env steps from "
            f"{first.get('check_worlds', '?')} of those states (the block at rest), and "
            "'pushing' after one env step from the states of envs.fetch.scripted's "
            f"controller {start} (stepped by the JAX env; block moved by then, m: {moved}"
            f"{touched}).",
            "",
            _common.markdown_table(header, rows),
        ]
    )


def run(argv=None) -> tuple[dict, pathlib.Path]:
    args = _args(argv)
    results = []
    import envs

    for name in args.tasks:
        for physics in args.physics:
            env = envs.make(name, physics=physics)
            # One reset / step compile per preset: the smaller N take the first worlds.
            visited, (state, step) = visited_states(env, max(args.sizes))
            pushed, picked = None, None
            if name.startswith(("FetchPush", "FetchPickAndPlace")):  # envs.fetch.scripted's
                touching = object_touches_robot(env.mj_model)
                pushed, picked = pushing_states(
                    env, name, state, step, args.check_worlds, args.push_steps, touching
                )
            del state, step
            for n in args.sizes:
                r = bench_case(env, visited, pushed, n, args, task=name, physics=physics)
                r.update(check_worlds=args.check_worlds, check_steps=args.check_steps,
                         push_steps=args.push_steps, pushing_from_step=picked)  # fmt: skip
                results.append(r)
                line = ", ".join(
                    f"{impl} {x['env_steps_per_s']:,.0f}/s ({x['vs_jax']:.2f}x, vs C "
                    f"{x['max_abs_qpos_vs_c']:.1e}, overflow {x['overflow']})"
                    for impl, x in r["impl"].items()
                )
                print(f"{name} [{physics}] N={n}: {line}", flush=True)
                # Rewritten after every case: a run cut off by a time limit keeps the cases
                # it finished.
                payload, json_path, md = _write(args, results)
    print(md)
    return payload, json_path


def _write(args, results: list[dict]):
    payload = _common.metadata(benchmark="warp-physics", results=results)
    payload["versions"].update(_common.versions(("mujoco-mjx", "warp-lang")))
    md = render(payload)
    json_path, _ = _common.write_results(args.out, "warp-physics", payload, md)
    return payload, json_path, md


if __name__ == "__main__":
    run()
