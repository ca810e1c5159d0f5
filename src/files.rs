//! The files selfcal writes (the campaign store and its journal, the models, the figures, the
//! exports, the robot side's log) are its owner's alone: 0600, their folders 0700, whatever
//! the umask. A campaign's recordings and the cell's configuration stay private to the
//! account the daemon runs as; a group that must read them is given access by the operator
//! (a systemd `UMask=` cannot widen these modes; `chmod` or ACLs can).

use std::fs::File;
use std::io;
use std::os::unix::fs::{DirBuilderExt, OpenOptionsExt, PermissionsExt};
use std::path::Path;

/// Mode of every file written.
pub const FILE_MODE: u32 = 0o600;
/// Mode of every folder created.
pub const FOLDER_MODE: u32 = 0o700;

/// Creates `path` and its missing parents, each new one 0700.
pub fn create_dir_all(path: &Path) -> io::Result<()> {
    std::fs::DirBuilder::new()
        .recursive(true)
        .mode(FOLDER_MODE)
        .create(path)
}

/// Creates (or truncates) `path` for writing, 0600 even if it existed with a wider mode.
pub fn create(path: &Path) -> io::Result<File> {
    let file = std::fs::OpenOptions::new()
        .write(true)
        .create(true)
        .truncate(true)
        .mode(FILE_MODE)
        .open(path)?;
    file.set_permissions(std::fs::Permissions::from_mode(FILE_MODE))?;
    Ok(file)
}

/// Writes `contents` to `path`, 0600.
pub fn write(path: &Path, contents: impl AsRef<[u8]>) -> io::Result<()> {
    io::Write::write_all(&mut create(path)?, contents.as_ref())
}

/// Narrows an existing file to 0600 (a store from before, a file a library created).
pub fn restrict(path: &Path) -> io::Result<()> {
    std::fs::set_permissions(path, std::fs::Permissions::from_mode(FILE_MODE))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn files_and_folders_are_the_owners_alone() {
        let dir = tempfile::tempdir().unwrap();
        let folder = dir.path().join("a/b");
        create_dir_all(&folder).unwrap();
        let file = folder.join("f");
        std::fs::write(&file, "wide").unwrap();
        std::fs::set_permissions(&file, std::fs::Permissions::from_mode(0o666)).unwrap();
        write(&file, "narrow").unwrap();
        let mode = |p: &Path| std::fs::metadata(p).unwrap().permissions().mode() & 0o777;
        assert_eq!(mode(&file), FILE_MODE);
        assert_eq!(mode(&folder), FOLDER_MODE);
        assert_eq!(mode(&dir.path().join("a")), FOLDER_MODE);
        assert_eq!(std::fs::read_to_string(&file).unwrap(), "narrow");
    }
}
