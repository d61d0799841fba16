//! Monodepth2 split files: one sample per line, `<date>/<drive_sync_folder> <frame_index> <side>`
//! (spec §6.2). The frame index may be zero-padded; the side is `l` (image_02) or `r` (image_03).
//! Odometry-style splits (`<seq> <frame> <side>`) use the same syntax.

use std::fmt;
use std::path::Path;

use crate::error::{Error, Result};

/// Which colour camera of the stereo rig.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum Side {
    /// `l` → KITTI raw `image_02`, odometry `image_2`.
    Left,
    /// `r` → KITTI raw `image_03`, odometry `image_3`.
    Right,
}

impl Side {
    /// `'l'` or `'r'`.
    pub fn letter(self) -> char {
        match self {
            Side::Left => 'l',
            Side::Right => 'r',
        }
    }

    /// KITTI camera number (2 or 3).
    pub fn camera(self) -> usize {
        match self {
            Side::Left => 2,
            Side::Right => 3,
        }
    }
}

/// One line of a split file.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct SplitEntry {
    /// e.g. `2011_09_26/2011_09_26_drive_0022_sync`.
    pub folder: String,
    pub frame: usize,
    pub side: Side,
    /// 1-based line number in the split file (0 for entries made in code).
    pub line: usize,
}

impl fmt::Display for SplitEntry {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{} {} {}", self.folder, self.frame, self.side.letter())
    }
}

/// Parses split text; `path` is used in error messages. Blank lines are skipped.
pub fn parse_split(text: &str, path: &Path) -> Result<Vec<SplitEntry>> {
    let mut out = Vec::new();
    for (i, raw) in text.lines().enumerate() {
        if raw.contains('\u{feff}') {
            return Err(Error::parse(
                path,
                i + 1,
                "has a byte-order mark (U+FEFF); save the split file as plain UTF-8 without BOM",
            ));
        }
        let line = raw.trim();
        if line.is_empty() {
            continue;
        }
        let toks: Vec<&str> = line.split_whitespace().collect();
        if toks.len() != 3 {
            return Err(Error::parse(
                path,
                i + 1,
                format!("expected `folder frame side`, got {line:?}"),
            ));
        }
        let frame: usize = toks[1].parse().map_err(|_| {
            Error::parse(
                path,
                i + 1,
                format!("frame index {:?} is not a non-negative integer", toks[1]),
            )
        })?;
        let side = match toks[2] {
            "l" => Side::Left,
            "r" => Side::Right,
            s => {
                return Err(Error::parse(
                    path,
                    i + 1,
                    format!("side {s:?} is not `l` or `r`"),
                ));
            }
        };
        let folder = toks[0];
        if folder.starts_with('/')
            || folder.starts_with('\\')
            || folder.split(['/', '\\']).any(|c| c == ".." || c.is_empty())
            || folder.contains(':')
        {
            return Err(Error::parse(
                path,
                i + 1,
                format!(
                    "folder {folder:?} must be a relative path inside the data root like \
                     `2011_09_26/2011_09_26_drive_0022_sync` (no `..`, no leading `/`)"
                ),
            ));
        }
        out.push(SplitEntry {
            folder: folder.to_string(),
            frame,
            side,
            line: i + 1,
        });
    }
    Ok(out)
}

/// Reads a split file.
pub fn read_split(path: &Path) -> Result<Vec<SplitEntry>> {
    let text = std::fs::read_to_string(path).map_err(|e| Error::io(path, e))?;
    parse_split(&text, path)
}

/// Writes a split file (one `folder frame side` per line, frame unpadded like Monodepth2's files).
pub fn write_split(path: &Path, entries: &[SplitEntry]) -> Result<()> {
    let mut s = String::new();
    for e in entries {
        s.push_str(&e.to_string());
        s.push('\n');
    }
    if let Some(dir) = path.parent() {
        std::fs::create_dir_all(dir).map_err(|e| Error::io(dir, e))?;
    }
    std::fs::write(path, s).map_err(|e| Error::io(path, e))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parses_padded_frames_and_sides() {
        let t = "2011_09_26/2011_09_26_drive_0022_sync 473 r\n\n2011_09_26/x 0000000005 l\n";
        let s = parse_split(t, Path::new("s.txt")).unwrap();
        assert_eq!(s.len(), 2);
        assert_eq!(s[0].frame, 473);
        assert_eq!(s[0].side, Side::Right);
        assert_eq!(s[1].frame, 5);
        assert_eq!(s[1].line, 3);
        assert_eq!(s[1].to_string(), "2011_09_26/x 5 l");
    }

    #[test]
    fn bad_lines_are_located() {
        for (t, want) in [
            ("a 1 l\nb 2\n", "s.txt:2"),
            ("a -1 l\n", "s.txt:1"),
            ("a 1 l\na 1 x\n", "s.txt:2"),
            ("\u{feff}a/b 1 l\n", "s.txt:1: has a byte-order mark"),
            ("a 1 l\n../x/y 1 l\n", "s.txt:2: folder \"../x/y\""),
            ("/etc/x 1 l\n", "s.txt:1"),
        ] {
            let e = parse_split(t, Path::new("s.txt")).unwrap_err().to_string();
            assert!(e.contains(want), "{e}");
        }
    }
}
