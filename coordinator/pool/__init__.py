"""The worker pool's coordinator side: a leased work queue (`queue`), its Zenoh server
(`server`), a job's session with local workers (`session`) and the one client every batch of
work goes through (`client`).  It knows envelopes and opaque payloads, not T-mazes; the GA,
the analysis and the study submit through the client."""
