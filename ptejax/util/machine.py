"""What a benchmark ran on (backend, device, JAX, CPUs, host, time): one dict for its JSON, one line for its log."""
import datetime
import os
import platform

import jax


def describe() -> dict:
    """The machine's facts; the first device stands for all of them."""
    return dict(backend=jax.default_backend(), device=jax.devices()[0].device_kind, jax=jax.__version__,
                cpus=os.cpu_count(), host=platform.node(), date=datetime.datetime.now().isoformat())


def line(m: dict) -> str:
    """The facts a benchmark prints first."""
    return f"backend {m['backend']}, device {m['device']}, jax {m['jax']}, {m['cpus']} CPUs"
