"""ehsa_jax: a differentiable, vectorized fleet simulator and PHM system for EHSA pairs."""
