"""Benches: what ``mrta bench`` measures, and the sites it measures on.

``paper`` runs the paper's scalability sweeps; ``hard`` the hard instance families (cold and
warm, beside the LP floor) whose worlds ``instances`` generates; ``inference`` times the
Inference Module and the loop with model-like answers; ``tasks`` checks the plan of each
inferred task; ``latency`` the live loop over a router; ``faults`` whole runs with a fault
injected. The algorithms they time are ``mrta.core``; nothing in ``mrta.core`` imports these.
"""
