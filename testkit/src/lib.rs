//! What the tests and benches of the workspace share, so that each test file keeps only its own
//! fixtures and assertions: a counting allocator ([`alloc`]), the files a run leaves behind read
//! back ([`files`]: CSV logs with the `csv` crate, JSON reports), child processes started and
//! stopped ([`process`]), and the helicopter fixture ([`fixtures`]). A dev-dependency only;
//! nothing here is part of a product.

pub mod alloc;
pub mod files;
pub mod fixtures;
pub mod process;

pub use alloc::{thread_allocations, CountingAllocator};
pub use files::{last_json_line, read_json, read_report_as, stderr_text, wait_for_file, write_file, CsvLog};
pub use process::{sigterm_all, sigterm_and_wait, spawn_run_logged};
