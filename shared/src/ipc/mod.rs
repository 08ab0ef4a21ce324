//! iceoryx2 services of a running mimic system (DESIGN.md §4). Being written by the IPC work.
