"""jaxvr: differentiable pre-integrated direct volume rendering (Kraus 2008) in JAX."""
