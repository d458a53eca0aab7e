"""The solvers of one start's rows and cost, by composition: the interface, the shared rows
evaluator, the stop rules and the front every caller uses (:mod:`.common`); SLSQP (:mod:`.slsqp`),
IPOPT (:mod:`.ipopt`), the dense interior point (:mod:`.interior`) and the elastic method
(:mod:`.elastic`), each a :class:`.common.RowsMethod` that a :class:`.common.Polisher` holds."""
