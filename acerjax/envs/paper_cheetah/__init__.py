"""dotRL's half-cheetah (Wawrzyński 2009) in pure JAX."""
