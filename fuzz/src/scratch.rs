//! Where the inputs of readers that take a path are written: one file name per format in a
//! folder of the calling thread, rewritten for every input, so a fuzzer's millions of inputs
//! leave one small folder per thread behind (removed when the thread ends) rather than
//! millions of files. Put `TMPDIR` on a RAM disk to keep them off the disk.

use std::path::PathBuf;

struct Folder(PathBuf);

impl Drop for Folder {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.0);
    }
}

thread_local! {
    static FOLDER: Folder = {
        let thread = format!("{:?}", std::thread::current().id());
        let digits: String = thread.chars().filter(char::is_ascii_digit).collect();
        Folder(std::env::temp_dir().join(format!("stpi-fuzz-{}-{digits}", std::process::id())))
    };
}

/// Writes `bytes` to `name` (a relative path) in this thread's folder and returns its path.
/// An unwritable temporary folder is the machine's fault, not the input's, hence the panic.
pub fn write(name: &str, bytes: &[u8]) -> PathBuf {
    FOLDER.with(|folder| {
        let path = folder.0.join(name);
        let parent = path.parent().expect("a file name under the folder");
        std::fs::create_dir_all(parent).expect("creating the fuzz scratch folder");
        std::fs::write(&path, bytes).expect("writing the fuzz scratch file");
        path
    })
}
