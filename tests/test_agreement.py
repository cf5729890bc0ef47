"""Outcome agreement of two runs, on constructed episode rows; and the deterministic-kernel flag."""
import os

import pytest

from ptejax.closedloop import agreement
from ptejax.util import determinism


def rows(successes, f=0, start=0):
    return [{"variant": "pte", "f": str(f), "episode": str(start + i), "success": str(s)} for i, s in enumerate(successes)]


def test_agreement_counts_the_common_episodes_only():
    a = rows([True, True, False, True])  # episodes 0-3
    b = rows([True, False, False, True, True, True])  # episodes 0-5: 4 and 5 are b's alone
    res = agreement.agreement(a, b)
    assert res == {"episodes": 4, "agree": 3, "agree_frac": 0.75, "success_a": 3, "success_b": 2, "only_a": 1, "only_b": 0}


def test_other_f_or_seedless_overlap_is_refused():
    with pytest.raises(ValueError, match="share no"):
        agreement.agreement(rows([True], f=0), rows([True], f=5))


def test_deterministic_ops_join_xla_flags_once_and_can_be_declined(monkeypatch):
    monkeypatch.setenv("XLA_FLAGS", "--xla_dump_to=/tmp/x")
    monkeypatch.delenv("PTEJAX_GPU_NONDETERMINISTIC", raising=False)
    assert determinism.deterministic_gpu_ops() and determinism.deterministic_gpu_ops()
    assert os.environ["XLA_FLAGS"] == "--xla_dump_to=/tmp/x " + determinism.FLAG
    monkeypatch.setenv("XLA_FLAGS", "")
    monkeypatch.setenv("PTEJAX_GPU_NONDETERMINISTIC", "1")
    assert not determinism.deterministic_gpu_ops() and os.environ["XLA_FLAGS"] == ""


def test_paired_speedup_uses_the_episodes_both_succeed():
    """Times against a reference on the same resets: only episodes both succeed count, by episode index."""
    timed = lambda f, times: [{"f": f, "episode": str(e), "success": str(t is not None), "success_time": str(t or "inf")}
                              for e, t in times.items()]
    ref = agreement.success_times(timed("expert", {0: 30.0, 1: 34.0, 2: 36.0, 3: 40.0}) + timed("0", {0: 99.0}), "expert")
    row = agreement.success_times(timed("10", {0: 15.0, 1: None, 2: 12.0, 5: 1.0}), "10")  # episode 5: no reference
    got = agreement.paired_speedup(ref, row)
    assert (got["episodes"], got["both_succeed"], got["success"]) == (4, 2, 0.75)
    assert (got["ref_time_s"], got["row_time_s"], got["speedup"]) == (33.0, 13.5, 33.0 / 13.5)
    with pytest.raises(ValueError, match="no episodes to pair"):
        agreement.paired_speedup(ref, agreement.success_times(timed("10", {0: 1.0}), "19"))
