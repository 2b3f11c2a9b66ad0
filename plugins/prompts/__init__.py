"""Built-in prompt sets (the paper's P1 generation, P2 verification, P3 regeneration)."""
