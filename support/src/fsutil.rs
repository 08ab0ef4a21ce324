//! Writing output files: one function, [`write_output`], that every output of every binary
//! goes through, and that decides by what the path is.
//!
//! - `-` is standard output.
//! - A regular file, or a path that does not exist yet, is written atomically: into a new
//!   temporary file in the same directory, flushed and synced, then renamed over the path, so a
//!   failure never leaves half a file under the final name and never damages the previous one.
//! - A character or block device or a FIFO (`/dev/null`, `/dev/stdout`, a named pipe) is opened
//!   for writing, neither created nor truncated, and written directly: renaming a temporary file
//!   over it would replace the device by a regular file.
//! - A symbolic link is followed to its final target, and that target is treated as above, so
//!   the link stays a link and the file it points to gets the content.
//! - A directory or a socket is refused with an error that says so.
//!
//! [`StreamingOutput`] is the same for an output written while a program runs (a long run's
//! log, row by row): a regular file is written into its temporary file as the rows come and
//! renamed into place by [`StreamingOutput::finish`], so memory does not grow with the run.

use std::fs::{File, OpenOptions};
use std::io::{self, BufWriter, Write};
use std::os::unix::fs::FileTypeExt;
use std::path::{Path, PathBuf};

/// The path that means standard output.
pub const STDOUT_PATH: &str = "-";

/// More symbolic links than this on the way to a target are refused, as the kernel does.
const MAX_SYMLINK_HOPS: usize = 40;

/// Whether `path` is `-`, standard output: commands that print a summary to standard output
/// move it to standard error then, so that it does not mix with the output.
pub fn is_stdout(path: &Path) -> bool {
    path.as_os_str() == STDOUT_PATH
}

/// Where [`write_output`] sends the bytes for a path.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum OutputKind {
    /// `-`: standard output.
    Stdout,
    /// A device or FIFO, written in place (the path after following symbolic links).
    Direct(PathBuf),
    /// A regular file or a new one, written atomically (the path after following symbolic links).
    Atomic(PathBuf),
}

/// Decides how [`write_output`] writes `path`; see the module documentation.
///
/// # Errors
/// A directory, a socket, a loop of symbolic links, or an error reading the path's metadata.
/// The error does not name the file: callers add that.
pub fn output_kind(path: &Path) -> io::Result<OutputKind> {
    if is_stdout(path) {
        return Ok(OutputKind::Stdout);
    }
    let target = follow_symlinks(path)?;
    let file_type = match std::fs::symlink_metadata(&target) {
        Ok(meta) => meta.file_type(),
        Err(e) if e.kind() == io::ErrorKind::NotFound => return Ok(OutputKind::Atomic(target)),
        Err(e) => return Err(e),
    };
    let via = || {
        if target.as_path() == path {
            String::new()
        } else {
            format!(" (the target {} of the symbolic link)", target.display())
        }
    };
    if file_type.is_file() {
        Ok(OutputKind::Atomic(target))
    } else if file_type.is_dir() {
        Err(io::Error::new(io::ErrorKind::IsADirectory, format!("is a directory{}; expected a file", via())))
    } else if file_type.is_char_device() || file_type.is_block_device() || file_type.is_fifo() {
        Ok(OutputKind::Direct(target))
    } else if file_type.is_socket() {
        Err(io::Error::new(
            io::ErrorKind::InvalidInput,
            format!("is a socket{}, which cannot be written as a file", via()),
        ))
    } else {
        Err(io::Error::new(io::ErrorKind::InvalidInput, format!("is neither a file nor a device{}", via())))
    }
}

/// `path` with every symbolic link along the last component followed (a relative link is taken
/// relative to the directory of the link); `path` itself when it is no link or does not exist.
fn follow_symlinks(path: &Path) -> io::Result<PathBuf> {
    let mut current = path.to_path_buf();
    for _ in 0..MAX_SYMLINK_HOPS {
        match std::fs::symlink_metadata(&current) {
            Ok(meta) if meta.file_type().is_symlink() => {
                let link = std::fs::read_link(&current)?;
                current = match current.parent() {
                    Some(dir) if link.is_relative() => dir.join(link),
                    _ => link,
                };
            }
            _ => return Ok(current),
        }
    }
    Err(io::Error::new(io::ErrorKind::InvalidInput, format!("more than {MAX_SYMLINK_HOPS} symbolic links in a row")))
}

/// Writes `path` through `write`, as the module documentation describes: `-` to standard
/// output, a device or FIFO in place, a regular or new file atomically (followed symbolic links
/// stay links).
///
/// # Errors
/// The first I/O error (from deciding, creating, writing, syncing or renaming). For a regular
/// file the temporary file is then removed and the previous file is unchanged. The error does
/// not name the file: callers add that.
pub fn write_output(path: &Path, write: impl FnOnce(&mut dyn Write) -> io::Result<()>) -> io::Result<()> {
    match output_kind(path)? {
        OutputKind::Stdout => {
            let mut w = BufWriter::new(io::stdout().lock());
            write(&mut w)?;
            w.flush()
        }
        OutputKind::Direct(target) => {
            // Neither create nor truncate: the path is a device or FIFO that must stay one.
            let file = OpenOptions::new().write(true).open(&target)?;
            let mut w = BufWriter::new(file);
            write(&mut w)?;
            w.flush()
        }
        OutputKind::Atomic(target) => write_atomically(&target, |w| write(w)),
    }
}

/// Writes `path` through `write`, atomically: into a new temporary file `.NAME.PID.N.tmp` in the
/// same directory (created with `create_new`, so nothing existing is clobbered), flushed and
/// synced, then renamed over `path`. For regular files only: outputs go through
/// [`write_output`], which calls this after checking what the path is.
fn write_atomically(path: &Path, write: impl FnOnce(&mut BufWriter<File>) -> io::Result<()>) -> io::Result<()> {
    let file_name = path.file_name().ok_or_else(|| io::Error::new(io::ErrorKind::InvalidInput, "not a file name"))?;
    let dir = match path.parent() {
        Some(d) if !d.as_os_str().is_empty() => d,
        _ => Path::new("."),
    };
    let (temp, file) = create_temp(dir, file_name)?;
    let result = (|| {
        let mut w = BufWriter::new(file);
        write(&mut w)?;
        w.flush()?;
        w.get_ref().sync_all()?;
        drop(w);
        std::fs::rename(&temp, path)
    })();
    if result.is_err() {
        let _ = std::fs::remove_file(&temp);
    }
    result
}

/// An output written piece by piece over a run, with [`write_output`]'s rules for what the path
/// is; buffered. A regular file appears under its name only when [`finish`](Self::finish)
/// succeeds; dropped unfinished (an error on the way), its temporary file is removed.
pub struct StreamingOutput {
    writer: BufWriter<Box<dyn Write + Send>>,
    /// The temporary file and the final path, for a regular file.
    rename: Option<(PathBuf, PathBuf)>,
}

impl StreamingOutput {
    /// Opens `path` for a streamed output.
    ///
    /// # Errors
    /// What [`write_output`] refuses (a directory, a socket, a missing directory), or an I/O
    /// error creating the file.
    pub fn create(path: &Path) -> io::Result<StreamingOutput> {
        let (sink, rename): (Box<dyn Write + Send>, _) = match output_kind(path)? {
            OutputKind::Stdout => (Box::new(io::stdout()), None),
            OutputKind::Direct(target) => (Box::new(OpenOptions::new().write(true).open(&target)?), None),
            OutputKind::Atomic(target) => {
                let file_name =
                    target.file_name().ok_or_else(|| io::Error::new(io::ErrorKind::InvalidInput, "not a file name"))?;
                let dir = match target.parent() {
                    Some(d) if !d.as_os_str().is_empty() => d.to_path_buf(),
                    _ => PathBuf::from("."),
                };
                let (temp, file) = create_temp(&dir, file_name)?;
                (Box::new(file), Some((temp, target)))
            }
        };
        Ok(StreamingOutput { writer: BufWriter::with_capacity(64 << 10, sink), rename })
    }

    /// Flushes, and for a regular file syncs it and renames it into place.
    ///
    /// # Errors
    /// An I/O error on the way (the temporary file is then removed).
    pub fn finish(mut self) -> io::Result<()> {
        self.writer.flush()?;
        if let Some((temp, target)) = self.rename.take() {
            // The file is the writer's; a sync through a second handle of it is the same sync.
            let synced = File::open(&temp).and_then(|f| f.sync_all());
            let result = synced.and_then(|()| std::fs::rename(&temp, &target));
            if result.is_err() {
                let _ = std::fs::remove_file(&temp);
            }
            return result;
        }
        Ok(())
    }
}

impl Write for StreamingOutput {
    fn write(&mut self, buf: &[u8]) -> io::Result<usize> {
        self.writer.write(buf)
    }

    fn flush(&mut self) -> io::Result<()> {
        self.writer.flush()
    }
}

impl Drop for StreamingOutput {
    fn drop(&mut self) {
        if let Some((temp, _)) = self.rename.take() {
            let _ = std::fs::remove_file(temp);
        }
    }
}

/// A new, empty file `.NAME.PID.N.tmp` in `dir`, created with `create_new` so that nothing
/// existing is clobbered, and its path.
fn create_temp(dir: &Path, file_name: &std::ffi::OsStr) -> io::Result<(PathBuf, File)> {
    let pid = std::process::id();
    let mut last = None;
    for n in 0..100u32 {
        let mut temp_name = std::ffi::OsString::from(".");
        temp_name.push(file_name);
        temp_name.push(format!(".{pid}.{n}.tmp"));
        let temp = dir.join(temp_name);
        match OpenOptions::new().write(true).create_new(true).open(&temp) {
            Ok(file) => return Ok((temp, file)),
            Err(e) if e.kind() == io::ErrorKind::AlreadyExists => last = Some(e),
            Err(e) => return Err(e),
        }
    }
    Err(last.unwrap_or_else(|| io::Error::other("no free temporary file name")))
}

/// `path` with `tag` before its extension (`out/report.json`, `rig_a` → `out/report.rig_a.json`;
/// `out/log` → `out/log.rig_a`): the file of one of several instances or rigs of a run, beside
/// the others.
pub fn tagged_path(path: &Path, tag: &str) -> PathBuf {
    let stem = path.file_stem().map(|s| s.to_string_lossy().into_owned()).unwrap_or_default();
    let name = match path.extension() {
        Some(ext) => format!("{stem}.{tag}.{}", ext.to_string_lossy()),
        None => format!("{stem}.{tag}"),
    };
    path.with_file_name(name)
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::os::unix::fs::symlink;

    fn names(dir: &Path) -> Vec<std::ffi::OsString> {
        let mut names: Vec<_> = std::fs::read_dir(dir).unwrap().map(|e| e.unwrap().file_name()).collect();
        names.sort();
        names
    }

    fn mkfifo(path: &Path) {
        let status = std::process::Command::new("mkfifo").arg(path).status().expect("run mkfifo");
        assert!(status.success(), "mkfifo {}", path.display());
    }

    #[test]
    fn a_streamed_file_appears_at_finish_and_an_unfinished_one_leaves_the_old_file_and_no_temporary() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("log.csv");
        std::fs::write(&path, "old\n").unwrap();
        let mut out = StreamingOutput::create(&path).unwrap();
        for k in 0..10_000 {
            writeln!(out, "{k},row").unwrap();
        }
        assert_eq!(std::fs::read_to_string(&path).unwrap(), "old\n", "not in place before finish");
        out.finish().unwrap();
        let text = std::fs::read_to_string(&path).unwrap();
        assert_eq!(text.lines().count(), 10_000);
        assert!(text.ends_with("9999,row\n"));
        let mut dropped = StreamingOutput::create(&path).unwrap();
        writeln!(dropped, "half").unwrap();
        drop(dropped);
        assert_eq!(std::fs::read_to_string(&path).unwrap(), text, "old content kept");
        assert_eq!(names(dir.path()).len(), 1, "no temporary left: {:?}", names(dir.path()));
        assert!(StreamingOutput::create(dir.path()).is_err(), "a directory is refused");
    }

    #[test]
    fn the_file_appears_whole_and_a_failed_write_leaves_the_old_one_and_no_temporary() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("out.csv");
        write_output(&path, |w| w.write_all(b"a,b\n1,2\n")).unwrap();
        assert_eq!(std::fs::read_to_string(&path).unwrap(), "a,b\n1,2\n");
        let failed = write_output(&path, |w| {
            w.write_all(b"half")?;
            Err(std::io::Error::other("disk on fire"))
        });
        assert_eq!(failed.unwrap_err().to_string(), "disk on fire");
        assert_eq!(std::fs::read_to_string(&path).unwrap(), "a,b\n1,2\n", "old content kept");
        assert_eq!(names(dir.path()).len(), 1, "no temporary left: {:?}", names(dir.path()));
        assert!(write_output(&dir.path().join("missing").join("x"), |_| Ok(())).is_err());
    }

    #[test]
    fn a_fifo_is_written_in_place_and_stays_a_fifo() {
        let dir = tempfile::tempdir().unwrap();
        let fifo = dir.path().join("pipe");
        mkfifo(&fifo);
        let reader = {
            let fifo = fifo.clone();
            std::thread::spawn(move || std::fs::read(fifo).unwrap())
        };
        write_output(&fifo, |w| w.write_all(b"u0,status\n1,optimal\n")).unwrap();
        assert_eq!(reader.join().unwrap(), b"u0,status\n1,optimal\n");
        assert!(std::fs::symlink_metadata(&fifo).unwrap().file_type().is_fifo(), "still a FIFO");
        assert_eq!(names(dir.path()), ["pipe"], "no temporary file");
    }

    #[test]
    fn a_character_device_is_written_in_place_and_stays_a_device() {
        // A null device of our own (root only), so that a failure cannot damage /dev/null.
        let dir = tempfile::tempdir().unwrap();
        let null = dir.path().join("null");
        let made = std::process::Command::new("mknod")
            .args(["-m", "666"])
            .arg(&null)
            .args(["c", "1", "3"])
            .status()
            .is_ok_and(|s| s.success());
        let (device, label) = if made { (null, "own null device") } else { (PathBuf::from("/dev/full"), "/dev/full") };
        if !made {
            eprintln!("not root: mknod refused, so the in-place write is checked on /dev/full only");
        }
        let before = std::fs::metadata(&device).unwrap();
        assert!(before.file_type().is_char_device(), "{label}");
        let result = write_output(&device, |w| w.write_all(&[b'x'; 20_000]));
        if made {
            result.unwrap();
        } else {
            // /dev/full refuses every write with ENOSPC: the error reaches the caller.
            assert_eq!(result.unwrap_err().raw_os_error(), Some(libc::ENOSPC));
        }
        let after = std::fs::metadata(&device).unwrap();
        assert!(after.file_type().is_char_device(), "{label} is still a character device");
        use std::os::unix::fs::MetadataExt;
        assert_eq!(after.rdev(), before.rdev(), "{label} is the same device");
    }

    #[test]
    fn a_write_to_a_full_device_fails_with_enospc() {
        let e = write_output(Path::new("/dev/full"), |w| w.write_all(b"report\n")).unwrap_err();
        assert_eq!(e.raw_os_error(), Some(libc::ENOSPC), "{e}");
        assert!(std::fs::metadata("/dev/full").unwrap().file_type().is_char_device());
    }

    #[test]
    fn a_symbolic_link_stays_a_link_and_its_target_gets_the_content_atomically() {
        let dir = tempfile::tempdir().unwrap();
        let sub = dir.path().join("data");
        std::fs::create_dir(&sub).unwrap();
        let target = sub.join("U.csv");
        std::fs::write(&target, "old\n").unwrap();
        let link = dir.path().join("latest.csv");
        symlink("data/U.csv", &link).unwrap();
        let chain = dir.path().join("chain.csv");
        symlink("latest.csv", &chain).unwrap();
        assert_eq!(output_kind(&chain).unwrap(), OutputKind::Atomic(sub.join("U.csv")));

        write_output(&chain, |w| w.write_all(b"new\n")).unwrap();
        for l in [&link, &chain] {
            assert!(std::fs::symlink_metadata(l).unwrap().file_type().is_symlink(), "{} is still a link", l.display());
        }
        assert_eq!(std::fs::read_to_string(&target).unwrap(), "new\n");
        assert_eq!(names(&sub), ["U.csv"], "the temporary file was renamed over the target");

        // A failed write leaves the target as it was.
        assert!(write_output(&link, |_| Err(io::Error::other("no"))).is_err());
        assert_eq!(std::fs::read_to_string(&target).unwrap(), "new\n");
        assert_eq!(names(&sub), ["U.csv"]);

        // A link to a file that does not exist yet creates that file.
        let dangling = dir.path().join("next.csv");
        symlink("data/next.csv", &dangling).unwrap();
        write_output(&dangling, |w| w.write_all(b"first\n")).unwrap();
        assert_eq!(std::fs::read_to_string(sub.join("next.csv")).unwrap(), "first\n");
        assert!(std::fs::symlink_metadata(&dangling).unwrap().file_type().is_symlink());
    }

    #[test]
    fn a_link_to_a_device_writes_the_device() {
        let dir = tempfile::tempdir().unwrap();
        let link = dir.path().join("out");
        symlink("/dev/full", &link).unwrap();
        assert_eq!(output_kind(&link).unwrap(), OutputKind::Direct(PathBuf::from("/dev/full")));
        assert_eq!(write_output(&link, |w| w.write_all(b"x\n")).unwrap_err().raw_os_error(), Some(libc::ENOSPC));
        assert!(std::fs::symlink_metadata(&link).unwrap().file_type().is_symlink());
    }

    #[test]
    fn a_directory_a_socket_and_a_link_loop_are_refused_and_left_alone() {
        let dir = tempfile::tempdir().unwrap();
        let e = write_output(dir.path(), |w| w.write_all(b"x")).unwrap_err();
        assert!(e.to_string().contains("is a directory"), "{e}");
        assert!(dir.path().is_dir());

        let socket = dir.path().join("sock");
        let _listener = std::os::unix::net::UnixListener::bind(&socket).unwrap();
        let e = write_output(&socket, |w| w.write_all(b"x")).unwrap_err();
        assert!(e.to_string().contains("is a socket"), "{e}");
        assert!(std::fs::symlink_metadata(&socket).unwrap().file_type().is_socket());

        let (a, b) = (dir.path().join("a"), dir.path().join("b"));
        symlink("b", &a).unwrap();
        symlink("a", &b).unwrap();
        let e = write_output(&a, |w| w.write_all(b"x")).unwrap_err();
        assert!(e.to_string().contains("symbolic links in a row"), "{e}");
        assert_eq!(names(dir.path()), ["a", "b", "sock"]);
    }

    /// The test's name, for the child run of this test binary.
    const HALF_WAY: &str = "fsutil::tests::a_write_that_fails_half_way_leaves_the_previous_file_whole";

    #[test]
    fn a_write_that_fails_half_way_leaves_the_previous_file_whole() {
        // In the child, a file-size limit makes the write fail after its first 4 KiB with EFBIG,
        // as a full disk fails it with ENOSPC: a real failure in the middle of a write.
        if let Some(path) = std::env::var_os("MIMIC_FSUTIL_HALF_WAY") {
            let e = write_output(Path::new(&path), |w| w.write_all(&[b'y'; 64 * 1024])).unwrap_err();
            assert_eq!(e.raw_os_error(), Some(libc::EFBIG), "{e}");
            return;
        }
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("report.json");
        let old = "{\"ticks\": 1000}\n";
        std::fs::write(&path, old).unwrap();
        let mut child = std::process::Command::new(std::env::current_exe().unwrap());
        child.args(["--exact", HALF_WAY, "--test-threads=1"]).env("MIMIC_FSUTIL_HALF_WAY", &path);
        // SAFETY: setrlimit and signal are async-signal-safe; nothing else runs before exec.
        unsafe {
            use std::os::unix::process::CommandExt;
            child.pre_exec(|| {
                let limit = libc::rlimit { rlim_cur: 4096, rlim_max: 4096 };
                if libc::setrlimit(libc::RLIMIT_FSIZE, &limit) != 0 {
                    return Err(io::Error::last_os_error());
                }
                // Ignored, a write beyond the limit fails instead of killing the process.
                libc::signal(libc::SIGXFSZ, libc::SIG_IGN);
                Ok(())
            });
        }
        let out = child.output().unwrap();
        let stdout = String::from_utf8_lossy(&out.stdout);
        assert!(
            out.status.success() && stdout.contains("1 passed"),
            "{stdout}{}",
            String::from_utf8_lossy(&out.stderr)
        );
        assert_eq!(std::fs::read_to_string(&path).unwrap(), old, "the previous file is whole");
        assert_eq!(names(dir.path()), ["report.json"], "no temporary left");
    }

    #[test]
    fn a_dash_means_standard_output() {
        assert_eq!(output_kind(Path::new("-")).unwrap(), OutputKind::Stdout);
        assert!(is_stdout(Path::new("-")));
        assert!(!is_stdout(Path::new("./-")));
        // `./-` is a file named `-`.
        let dir = tempfile::tempdir().unwrap();
        let dash = dir.path().join("-");
        assert_eq!(output_kind(&dash).unwrap(), OutputKind::Atomic(dash));
    }
}
