"""`swarm bench`: timings of this machine, in one process (`inproc`), of the local-QP backends
(`solvers`) and of the deployed system (`deploy`)."""
