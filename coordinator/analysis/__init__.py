"""The paper's analysis: sweeps through the pool (`sweeps`), the commands (`commands`), the
figures (`figures`) and the report page (`report`)."""
