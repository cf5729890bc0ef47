"""ptejax.util.profiling's trace bookkeeping on constructed input (no trace, no simulation)."""
from ptejax.util import profiling as profile_env

HLO = """HloModule jit_f

FileNames
1 "/site-packages/mujoco/mjx/_src/solver.py"
2 "/work/ptejax/sim/control.py"

FunctionNames
1 "solve"

FileLocations
1 {file_name_id=1 function_name_id=1 line=10 end_line=10 column=1 end_column=2}
2 {file_name_id=2 function_name_id=1 line=20 end_line=20 column=1 end_column=2}

StackFrames
1 {file_location_id=2 parent_frame_id=1}
2 {file_location_id=1 parent_frame_id=1}

ENTRY %main {
  %fusion.3 = f32[4]{0} fusion(%p), kind=kLoop, calls=%fc, metadata={op_name="jit(f)/solve/mul" stack_frame_id=2}
  ROOT %add.1 = f32[4]{0} add(%a, %b), metadata={op_name="jit(f)/add" stack_frame_id=1}
  %copy.2 = f32[4]{0} copy(%a), metadata={op_name="jit(f)/copy" source_file="/x/collision_convex.py" source_line=3}
}
"""


def test_ops_map_to_their_source_files():
    src = profile_env.hlo_sources(HLO)
    assert src["fusion.3"] == ("solver.py", "jit(f)/solve/mul")
    assert src["add.1"] == ("control.py", "jit(f)/add")
    assert src["copy.2"][0] == "collision_convex.py"
    assert [profile_env.category(s) for s in ("solver.py", "collision_convex.py", "control.py", "?")] == \
        ["mjx solver", "mjx collision", "control", "?"]


def test_kernel_time_is_summed_by_category_and_busy_time_is_a_union():
    assert profile_env.busy_ns([(0, 10), (5, 15), (20, 30), (21, 22)]) == 25
    events = [("k1", 0, 10, {"hlo_op": "fusion.3"}), ("k2", 5, 10, {"hlo_op": "add.1"}),
              ("MemcpyD2H", 40, 2, {}), ("k3", 50, 4, {"hlo_op": "while.9"})]  # a CPU loop thunk: skipped
    out = profile_env.summarize(events, profile_env.hlo_sources(HLO), wall_s=1e-7, ctrl_steps=2)
    assert out["kernels"] == 2 and out["copies"] == {"MemcpyD2H": 1}
    assert out["by_category_us_per_ctrl_step"] == {"mjx solver": 0.005, "control": 0.005, "copies": 0.001}
    assert abs(out["busy_fraction"] - (15 + 2 + 4) / 100) < 1e-9


def test_scope_path_strips_transforms_and_tells_backward():
    assert profile_env.scope_path("jit(train_step)/transpose(jvp(vmap(encoder)))/mlp/dropout/mul") == \
        (True, ("encoder", "mlp", "dropout"))
    assert profile_env.scope_path("jit(s)/while/body/jvp(vmap(cvae))/encoder/attention/dot_general") == \
        (False, ("while", "body", "cvae", "encoder", "attention"))
    assert profile_env.scope_path("jit(f)/add") == (False, ())


def test_by_scope_takes_the_outer_part_and_the_inner_kind():
    sources = {"a": ("x.py", "jit(f)/jvp(vmap(cvae))/encoder/attention/dot_general"),
               "b": ("x.py", "jit(f)/transpose(jvp(vmap(encoder)))/mlp/dropout/mul"),
               "c": ("x.py", "jit(f)/adamw/mul")}
    events = [("nvjet_gemm", 0, 2e6, {"hlo_op": "a"}), ("loop_fusion", 2e6, 4e6, {"hlo_op": "b"}),
              ("loop_fusion", 8e6, 1e6, {"hlo_op": "c"}), ("sm90_xmma_fprop_x", 9e6, 1e6, {"hlo_op": "zz"})]
    out = profile_env.by_scope(events, sources, ("cvae", "encoder", "adamw"), ("attention", "mlp", "dropout"),
                               steps=2)
    assert out["by_scope"] == {"bwd encoder/dropout": 2.0, "fwd cvae/attention": 1.0, "fwd adamw/other": 0.5,
                               "fwd other/other": 0.5}
    assert out["by_kernel_kind"] == {"fusion": 2.5, "gemm": 1.0, "conv": 0.5}
    assert out["kernels_per_step"] == 2 and abs(out["busy_fraction"] - 0.8) < 1e-9  # 8 of 10 ms
    assert list(out["unmatched_top"]) == ["sm90_xmma_fprop_x (hlo_op zz)"]


def test_train_step_ops_carry_the_model_scopes():
    """The tiny train step's lowered HLO: every convolution is the backbone's conv, forward and backward, and
    the encoder's attention and the optimiser's update are named (what the train-step profile sums by)."""
    import collections

    import jax

    from ptejax.nn import optim
    from ptejax.data import datasets
    from ptejax.policies import act
    from ptejax.training import train
    cfg = act.preset("tiny")
    eps, lengths, _ = datasets.synthetic(2, t_max=30, state_dim=cfg.state_dim, image_hw=cfg.image_hw)
    ds = datasets.from_episodes(eps, lengths)
    state = jax.eval_shape(lambda: train.init_state(jax.random.PRNGKey(0), cfg))
    lowered = train.jit_train_step.lower(state, datasets.to_device(ds), jax.random.PRNGKey(1), cfg=cfg,
                                         ocfg=optim.AdamWConfig(), batch_size=2, mesh=train.make_mesh(jax.devices()[:1]))
    hlo = lowered.as_text(dialect="hlo", debug_info=True)
    src = profile_env.hlo_sources(hlo)
    seen = collections.Counter()
    for line in hlo.splitlines():
        name = line.split("=")[0].strip()
        back, path = profile_env.scope_path(src.get(name, ("?", ""))[1])
        if " convolution(" in line:
            assert path[0] == "backbone" and path[-1] == "conv", (name, path)
            seen["bwd conv" if back else "fwd conv"] += 1
        seen.update(f"{'bwd' if back else 'fwd'} {s}" for s in set(path) & {"attention", "adamw", "group_norm"})
    assert seen["fwd conv"] == 2 * len(cfg.cnn_channels) and seen["bwd conv"] > 0, seen
    assert all(seen[k] for k in ("fwd attention", "bwd attention", "fwd adamw", "fwd group_norm", "bwd group_norm")), seen


def test_top_ops_sums_device_events_of_the_newest_trace(tmp_path):
    import gzip
    import json
    events = {"traceEvents": [
        {"ph": "M", "name": "process_name", "pid": 1, "args": {"name": "/host:CPU"}},
        {"ph": "M", "name": "process_name", "pid": 2, "args": {"name": "/device:GPU:0"}},
        {"ph": "X", "pid": 2, "name": "gemm", "dur": 1500}, {"ph": "X", "pid": 2, "name": "fusion", "dur": 400},
        {"ph": "X", "pid": 2, "name": "gemm", "dur": 500}, {"ph": "X", "pid": 1, "name": "host_op", "dur": 9000}]}
    (tmp_path / "a" / "b").mkdir(parents=True)
    with gzip.open(tmp_path / "a" / "b" / "x.trace.json.gz", "wt") as f:
        json.dump(events, f)
    assert profile_env.top_ops(tmp_path, n=5) == [("gemm", 2.0), ("fusion", 0.4)]  # ms; the host's op left out
    assert profile_env.top_ops(tmp_path / "none") == [] and profile_env.trace_by_scope(tmp_path, "", 1) == {}
