"""The genetic algorithm (`ga`), its run loop over the pool (`run`) and the run directory (`rundir`)."""
