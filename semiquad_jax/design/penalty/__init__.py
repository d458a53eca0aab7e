"""The penalty search: random starts (with the closing-impact rule relaxed first, :mod:`.warmstart`),
Adam on the penalty objective (:mod:`.adam`, checkpointed by :mod:`.checkpoint`), the Gauss–Newton
polish (:mod:`.polish`), verification and ranking (:mod:`.multistart`), and the continuation of a
gait along a family of problems (:mod:`.continuation`)."""
