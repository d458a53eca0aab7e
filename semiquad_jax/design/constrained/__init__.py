"""The constrained search: screened random starts (:mod:`.starts`), each solved on the exact rows
by the per-start solver (:mod:`.start_solver`, with the solvers of :mod:`.solvers`) in worker
processes (:mod:`.solve`), verified by the simulator of record against the requested margins
(:mod:`.margins`), ranked and saved (:mod:`.search`)."""
