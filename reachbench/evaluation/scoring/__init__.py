"""How a solver's values are scored: error metrics, where they are taken (grid nodes or
sampled states), non-finite values, and the certain errors a bound reference shows."""
