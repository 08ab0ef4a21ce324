//! Shared-memory message payloads (DESIGN.md §4). Being written by the IPC work.
