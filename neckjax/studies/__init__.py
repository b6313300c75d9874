"""Studies over many simulations: population Monte Carlo (:mod:`.population`) and gradient
sensitivity (:mod:`.sensitivity`)."""
