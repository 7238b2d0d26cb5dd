"""The worker pool's coordinator side: a leased work queue (`queue`), its Zenoh server
(`server`) and a job's session with local workers (`session`).  It knows envelopes and
opaque payloads, not T-mazes; the GA and the analysis are its two clients."""
