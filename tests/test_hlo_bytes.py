"""hlo_bytes against bytes counted by hand for small compiled programs, and the roofline's max."""
import jax
import jax.numpy as jnp
import pytest

from ptejax.util import hlo_bytes


def bytes_of(f, *args) -> dict:
    return hlo_bytes.kernel_bytes(jax.jit(f).lower(*args).compile().as_text())


def test_a_matmul_reads_both_operands_and_writes_the_product():
    out = bytes_of(lambda a, b: a @ b, jnp.ones((64, 32)), jnp.ones((32, 16)))
    assert out["bytes"] == 4 * (64 * 32 + 32 * 16 + 64 * 16)


def test_a_slice_of_a_big_operand_counts_the_slice_not_the_operand():
    """(x * 2 + 1).sum() reads x once and writes it once; the 10 sliced elements of `big` count 40 bytes, not 400 kB."""
    out = bytes_of(lambda x, big, i: (x * 2 + 1).sum() + jax.lax.dynamic_slice(big, (i,), (10,)).sum(),
                   jnp.ones(1000), jnp.ones(100_000), 3)
    assert 8000 + 40 <= out["bytes"] < 8000 + 40 + 5000  # + the partial sums' few kB, far below big's 400 kB


def test_a_loop_counts_its_body_once_per_trip():
    """A scan of 7 steps over rows of x: each trip reads the carry and one row and writes the carry."""
    out = bytes_of(lambda c, x: jax.lax.scan(lambda c, r: (c * 2 + r, None), c, x)[0], jnp.ones(100), jnp.ones((7, 100)))
    assert 7 * 1200 <= out["bytes"] < 7 * 2800  # whole-x reads each trip would be >= 7 * 2800


def test_the_bound_is_the_larger_of_compute_and_memory():
    r = hlo_bytes.roofline_ms(flops=1e12, bytes_moved=3e9, peak_flops=1e15, bandwidth=3e12)  # 1 ms vs 1 ms
    assert r["compute_ms"] == pytest.approx(1.0) and r["memory_ms"] == pytest.approx(1.0)
    r = hlo_bytes.roofline_ms(flops=1e12, bytes_moved=6e9, peak_flops=1e15, bandwidth=3e12)
    assert r["bound_ms"] == pytest.approx(2.0) and r["bound_by"] == "memory"


def test_text_without_an_entry_is_refused():
    with pytest.raises(ValueError, match="no ENTRY computation"):
        hlo_bytes.kernel_bytes("HloModule m\n")


def test_a_custom_calls_scratch_workspace_is_not_traffic():
    """A cuDNN-style custom call returns (result, u8[n] scratch): the scratch is the library's, not DRAM traffic."""
    text = """HloModule m
ENTRY %main (p: f32[100]) -> (f32[10], u8[1000000]) {
  %p = f32[100]{0} parameter(0)
  ROOT %cc = (f32[10]{0}, u8[1000000]{0}) custom-call(%p), custom_call_target="__cudnn$convForward"
}
"""
    assert hlo_bytes.kernel_bytes(text)["bytes"] == 400 + 40
