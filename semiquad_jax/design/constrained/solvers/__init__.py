"""The solvers of one start's rows and cost: SLSQP (:mod:`.slsqp`, also the shared compiled rows
and Jacobians), IPOPT (:mod:`.ipopt`), the dense interior point (:mod:`.interior`) and the elastic
method (:mod:`.elastic`)."""
