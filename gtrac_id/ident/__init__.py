"""Identification: fit the built-in model's parameters to logs (CasADi multiple shooting)."""
