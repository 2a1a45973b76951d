"""The scorer of policies against the DDP cost (:mod:`.evaluate`) and its plots (:mod:`.plots`)."""
