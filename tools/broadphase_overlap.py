"""How many contact pairs have overlapping bounding spheres during demonstrator episodes (max_geom_pairs safety)."""
import argparse
import jax, jax.numpy as jnp, numpy as np
from ptejax.util import cpu
from ptejax.sim import env, expert
cpu.pin_if_cpu_only()  # before JAX starts its backend (ptejax/util/cpu.py)
from ptejax.util import cli
_p = argparse.ArgumentParser(description=__doc__)
_p.add_argument("task", choices=sorted(env.TASKS))
_p.add_argument("batch", type=cli.int_at_least(1), help="episodes")
task, B = (lambda a: (a.task, a.batch))(_p.parse_args())
world = env.make(env.EnvConfig(task=task))
m = world.model
g1, g2 = np.asarray(m.pair_geom1), np.asarray(m.pair_geom2)
rb = np.asarray(m.geom_rbound)
def count(d):
    dist = jnp.linalg.norm(d.geom_xpos[g2] - d.geom_xpos[g1], axis=-1) - (rb[g1] + rb[g2])
    return jnp.sum(dist < 0), jnp.sum(d._impl.contact.dist < 0)
def episode(key, cond):
    kr, kp = jax.random.split(key)
    st = env.reset(world, kr, cond); plan = expert.plan(world, st, kp, expert.ExpertConfig.for_task(task))
    def body(st, _):
        st = env.step(world, st, expert.action(world, plan, st))
        return st, count(st.data)
    st, (n, a) = jax.lax.scan(body, st, None, length=world.cfg.max_steps)
    return st.success, n, a
f = jax.jit(jax.vmap(episode))
succ, n, a = f(jax.random.split(jax.random.PRNGKey(1), B), jnp.arange(B) % 4)
n = np.asarray(n); a = np.asarray(a)
print(task, "pairs", len(g1), "success", float(np.mean(succ)), "overlap max", n.max(), "p99.9", np.percentile(n, 99.9),
      "hist", np.bincount(n.ravel()).tolist(), "active contacts max", a.max())
