//! Results of stride runs and experiments, computed from their JSONL metrics alone.
