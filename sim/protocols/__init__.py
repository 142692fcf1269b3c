"""The simulator's wire protocols, servo side: one module per protocol."""
