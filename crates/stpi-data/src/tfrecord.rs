//! TFRecord framing: per record `u64 length (LE) · u32 masked_crc32c(length) · data ·
//! u32 masked_crc32c(data)`, CRC-32C (Castagnoli) masked as TensorFlow does so that a CRC stored
//! inside data does not look like a valid CRC of it.

use std::fs::File;
use std::io::{BufReader, Read, Seek, SeekFrom};
use std::path::{Path, PathBuf};

use crate::error::{DataError, Location, Result};

const MASK_DELTA: u32 = 0xa282_ead8;
const HEADER_LEN: u64 = 12;
const FOOTER_LEN: u64 = 4;

pub fn masked_crc32c(bytes: &[u8]) -> u32 {
    let crc = crc32c::crc32c(bytes);
    crc.rotate_right(15).wrapping_add(MASK_DELTA)
}

/// Where one record's data sits in its file.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct RecordSpan {
    /// Byte offset of the record's data (after the 12-byte header).
    pub data_offset: u64,
    pub len: u64,
}

/// The records of one TFRecord file, indexed by a header-only pass so that an episode (a few MB
/// of JPEGs in DROID) is read only when asked for.
#[derive(Debug, Clone)]
pub struct TfRecordFile {
    pub path: PathBuf,
    pub records: Vec<RecordSpan>,
}

fn record_at(path: &Path, n: usize, offset: u64) -> Location {
    Location::at(path).field(format!("record {n} at byte {offset}"))
}

fn read_exact_or_truncated(
    reader: &mut impl Read,
    buf: &mut [u8],
    at: impl Fn() -> Location,
    what: &str,
) -> Result<()> {
    reader.read_exact(buf).map_err(|e| match e.kind() {
        std::io::ErrorKind::UnexpectedEof => DataError::malformed(
            at(),
            "TFRecord",
            format!("file ends inside the {what} ({} bytes expected)", buf.len()),
        ),
        _ => DataError::io(at(), e),
    })
}

impl TfRecordFile {
    /// Indexes the file, checking every length CRC (a bad length would misplace every record
    /// after it). Data CRCs are checked when a record is read.
    pub fn open(path: &Path) -> Result<Self> {
        let file = File::open(path).map_err(|e| DataError::io(Location::at(path), e))?;
        let size = file
            .metadata()
            .map_err(|e| DataError::io(Location::at(path), e))?
            .len();
        let mut reader = BufReader::new(file);
        let mut records = Vec::new();
        let mut offset = 0u64;
        while offset < size {
            let n = records.len();
            let at = || record_at(path, n, offset);
            let mut header = [0u8; HEADER_LEN as usize];
            read_exact_or_truncated(&mut reader, &mut header, at, "record header")?;
            let (len_bytes, crc_bytes) = header.split_at(8);
            let stored =
                u32::from_le_bytes([crc_bytes[0], crc_bytes[1], crc_bytes[2], crc_bytes[3]]);
            let computed = masked_crc32c(len_bytes);
            if stored != computed {
                return Err(DataError::Crc {
                    at: Box::new(at()),
                    what: "length header",
                    stored,
                    computed,
                });
            }
            let mut len8 = [0u8; 8];
            len8.copy_from_slice(len_bytes);
            let len = u64::from_le_bytes(len8);
            let end = offset
                .checked_add(HEADER_LEN + FOOTER_LEN)
                .and_then(|v| v.checked_add(len));
            match end {
                Some(end) if end <= size => {
                    records.push(RecordSpan {
                        data_offset: offset + HEADER_LEN,
                        len,
                    });
                    reader
                        .seek(SeekFrom::Start(end))
                        .map_err(|e| DataError::io(at(), e))?;
                    offset = end;
                }
                _ => {
                    return Err(DataError::malformed(
                        at(),
                        "TFRecord",
                        format!("record of {len} bytes runs past the end of the {size}-byte file"),
                    ));
                }
            }
        }
        Ok(TfRecordFile {
            path: path.to_path_buf(),
            records,
        })
    }

    /// Reads record `n`'s data and checks its CRC.
    pub fn read(&self, n: usize) -> Result<Vec<u8>> {
        let span = self.records.get(n).copied().ok_or_else(|| {
            DataError::invalid(
                Location::at(&self.path),
                format!("a record index below {}", self.records.len()),
                n.to_string(),
            )
        })?;
        let at = || record_at(&self.path, n, span.data_offset - HEADER_LEN);
        let mut file = File::open(&self.path).map_err(|e| DataError::io(at(), e))?;
        file.seek(SeekFrom::Start(span.data_offset))
            .map_err(|e| DataError::io(at(), e))?;
        let len = usize::try_from(span.len).map_err(|_| {
            DataError::malformed(at(), "TFRecord", "record larger than this machine's memory")
        })?;
        let mut data = vec![0u8; len];
        read_exact_or_truncated(&mut file, &mut data, at, "record data")?;
        let mut footer = [0u8; 4];
        read_exact_or_truncated(&mut file, &mut footer, at, "data CRC")?;
        let stored = u32::from_le_bytes(footer);
        let computed = masked_crc32c(&data);
        if stored != computed {
            return Err(DataError::Crc {
                at: Box::new(at()),
                what: "record data",
                stored,
                computed,
            });
        }
        Ok(data)
    }
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;

    /// Frames records the way TensorFlow's writer does (used to build test shards in memory).
    pub(crate) fn frame(records: &[&[u8]]) -> Vec<u8> {
        let mut out = Vec::new();
        for data in records {
            let len = (data.len() as u64).to_le_bytes();
            out.extend_from_slice(&len);
            out.extend_from_slice(&masked_crc32c(&len).to_le_bytes());
            out.extend_from_slice(data);
            out.extend_from_slice(&masked_crc32c(data).to_le_bytes());
        }
        out
    }

    pub(crate) fn write_temp(name: &str, bytes: &[u8]) -> PathBuf {
        let dir = std::env::temp_dir().join(format!("stpi-data-test-{}", std::process::id()));
        std::fs::create_dir_all(&dir).expect("temp dir");
        let path = dir.join(name);
        std::fs::write(&path, bytes).expect("temp file");
        path
    }

    #[test]
    fn crc32c_matches_the_published_check_value() {
        // CRC-32C("123456789") = 0xE3069283 (RFC 3720 B.4 check value).
        assert_eq!(crc32c::crc32c(b"123456789"), 0xe306_9283);
    }

    #[test]
    fn reads_records_back() {
        let path = write_temp("ok.tfrecord", &frame(&[b"hello", b"", b"world!"]));
        let f = TfRecordFile::open(&path).unwrap();
        assert_eq!(f.records.len(), 3);
        assert_eq!(f.read(0).unwrap(), b"hello");
        assert_eq!(f.read(1).unwrap(), b"");
        assert_eq!(f.read(2).unwrap(), b"world!");
        assert!(f.read(3).is_err());
    }

    #[test]
    fn bad_data_crc_names_the_record() {
        let mut bytes = frame(&[b"hello", b"world!"]);
        let second_data = 12 + 5 + 4 + 12;
        bytes[second_data] ^= 0x01;
        let path = write_temp("bad-data.tfrecord", &bytes);
        let f = TfRecordFile::open(&path).unwrap();
        assert!(f.read(0).is_ok());
        let e = f.read(1).unwrap_err().to_string();
        assert!(e.contains("record 1 at byte 21"), "{e}");
        assert!(e.contains("CRC mismatch in record data"), "{e}");
    }

    #[test]
    fn bad_length_crc_and_truncation_are_caught_when_indexing() {
        let mut bytes = frame(&[b"hello"]);
        bytes[9] ^= 0xff;
        let e = TfRecordFile::open(&write_temp("bad-len.tfrecord", &bytes)).unwrap_err();
        assert!(
            e.to_string().contains("CRC mismatch in length header"),
            "{e}"
        );

        let bytes = frame(&[b"hello"]);
        let e = TfRecordFile::open(&write_temp("short.tfrecord", &bytes[..bytes.len() - 2]))
            .unwrap_err();
        assert!(e.to_string().contains("runs past the end"), "{e}");
        let e = TfRecordFile::open(&write_temp("stub.tfrecord", &bytes[..5])).unwrap_err();
        assert!(
            e.to_string().contains("file ends inside the record header"),
            "{e}"
        );
    }
}
