"""Who hears whom: graphs and their switching (:mod:`~iiwa_coop.comms.topology`), the
seeded plan of faults (:mod:`~iiwa_coop.comms.faults`) and what each arm receives through
them (:mod:`~iiwa_coop.comms.network`)."""
