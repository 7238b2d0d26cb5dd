"""Studies: a grid of GA runs on one pool (`run`), the study file (`spec`), behavioural
fingerprints and strategy classes (`fingerprint`), the paper's claims (`claims`), the tables and
page (`report`) and `coordinator study` (`commands`)."""
