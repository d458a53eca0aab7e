"""The design problem of a space: the penalty objective of the penalty search
(:mod:`.objective`) and the exact rows of the constrained search (:mod:`.constraints`)."""
