//! The record of a run (`pixelstage run --record`): every message of every data
//! channel, in the order the run's recorder took them, with the tick it was
//! published in. `pixelstage replay` feeds it back to processes; anything that
//! speaks these contracts can read it.
//!
//! A record is a folder `record/` in the run's output folder:
//! - `meta.json`: [`Meta`] (format, version, the resolved launch, the tick, whether
//!   frames were kept, each channel's index, path, type and size);
//! - `messages.bin`: a 16-byte file header, then one entry per message.
//!
//! The file header is `b"PXSREC\0\0"`, the format version as a little-endian `u32`
//! ([`VERSION`]) and four zero bytes. An entry is a 16-byte header, the tick as a
//! little-endian `u64`, the kind as one byte (a channel's index in
//! [`Channel::ALL`], or [`PUBLISHED`]), three zero bytes and the payload length
//! as a little-endian `u32`, followed by the payload:
//! - a channel's message: the bytes of its `#[repr(C)]` type as it lay in shared
//!   memory (native, little-endian layout, no padding; [`crate::msg`]);
//! - a frame: its [`FrameHeader`]'s bytes, then its pixels;
//! - [`PUBLISHED`]: the channel mask (`u64`) the processes reported publishing on
//!   during the tick (what wakes subscribers in lockstep).
//!
//! Ticks never decrease. A record cut short by a crash reads up to its last whole
//! entry ([`Reader::next`] reports the cut as [`RecordError::Truncated`]).

use std::io::{BufReader, BufWriter, Read, Write};
use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use crate::msg::{Display, FrameHeader, Measurement, PlantModel, Setpoint, StageTruth, Telemetry};
use crate::names::Channel;

/// The first bytes of `messages.bin`.
pub const MAGIC: [u8; 8] = *b"PXSREC\0\0";
/// The format version this build writes and reads.
pub const VERSION: u32 = 2;
/// Kind byte of a tick's published-channel mask.
pub const PUBLISHED: u8 = 255;
/// Largest frame entry read back (header and pixels), bytes: a 4096 x 4096 16-bit frame.
pub const MAX_FRAME_BYTES: usize = 4096 * 4096 * 2 + std::mem::size_of::<FrameHeader>();
/// Largest `meta.json` read back, bytes.
pub const MAX_META_BYTES: u64 = 4 << 20;

/// Errors reading or writing a record, each naming the file and where.
#[derive(Debug, thiserror::Error)]
pub enum RecordError {
    /// The file could not be opened, read or written.
    #[error("{path}: {err}")]
    Io {
        /// The file.
        path: PathBuf,
        /// What the system said.
        err: std::io::Error,
    },
    /// Not a record of this format.
    #[error("{path}: not a pixelstage record ({what})")]
    Format {
        /// The file.
        path: PathBuf,
        /// What is wrong.
        what: String,
    },
    /// An entry that cannot be right: unknown kind, wrong size, a tick going back.
    #[error("{path}: entry {index} at byte {offset}: {what}")]
    Entry {
        /// The file.
        path: PathBuf,
        /// Entry number, from 0.
        index: u64,
        /// Byte offset of its header.
        offset: u64,
        /// What is wrong.
        what: String,
    },
    /// The file ends inside an entry (the run stopped while writing it).
    #[error("{path}: cut short at byte {offset}, inside entry {index} (the entries before it are whole)")]
    Truncated {
        /// The file.
        path: PathBuf,
        /// Entry number, from 0.
        index: u64,
        /// Byte offset of the cut entry's header.
        offset: u64,
    },
}

/// One channel as `meta.json` describes it.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct ChannelInfo {
    /// Kind byte of its entries.
    pub index: u8,
    /// Its path below the run prefix.
    pub path: String,
    /// The Rust type of its messages.
    pub r#type: String,
    /// Size of one message, bytes (frames: of the header; the pixels follow).
    pub size: usize,
}

/// `meta.json`.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct Meta {
    /// `"pixelstage-record"`.
    pub format: String,
    /// [`VERSION`].
    pub version: u32,
    /// The recorded run's id.
    pub run_id: String,
    /// The launch as the run resolved it (overrides applied), as its processes saw it.
    pub launch: serde_json::Value,
    /// Servo tick, ns.
    pub tick_ns: u64,
    /// Were frames recorded?
    pub frames: bool,
    /// Every channel.
    pub channels: Vec<ChannelInfo>,
}

impl Meta {
    /// The description of a run's record.
    pub fn new(run_id: &str, launch: serde_json::Value, tick_ns: u64, frames: bool) -> Meta {
        Meta {
            format: "pixelstage-record".to_string(),
            version: VERSION,
            run_id: run_id.to_string(),
            launch,
            tick_ns,
            frames,
            channels: Channel::ALL
                .iter()
                .enumerate()
                .map(|(i, &c)| ChannelInfo {
                    index: i as u8,
                    path: c.path().to_string(),
                    r#type: type_name(c).to_string(),
                    size: message_size(c),
                })
                .collect(),
        }
    }

    /// Read `dir/meta.json` and check it is a record this build reads.
    pub fn read(dir: &Path) -> Result<Meta, RecordError> {
        let path = dir.join("meta.json");
        let io = |source| RecordError::Io {
            path: path.clone(),
            err: source,
        };
        let f = std::fs::File::open(&path).map_err(io)?;
        let mut text = Vec::new();
        f.take(MAX_META_BYTES + 1)
            .read_to_end(&mut text)
            .map_err(io)?;
        let format = |what: String| RecordError::Format {
            path: path.clone(),
            what,
        };
        if text.len() as u64 > MAX_META_BYTES {
            return Err(format(format!("larger than {MAX_META_BYTES} bytes")));
        }
        let m: Meta = serde_json::from_slice(&text).map_err(|e| format(e.to_string()))?;
        if m.format != "pixelstage-record" || m.version != VERSION {
            return Err(format(format!(
                "format {:?} version {}, this build reads pixelstage-record version {VERSION}",
                m.format, m.version
            )));
        }
        if m.channels != Meta::new("", serde_json::Value::Null, 0, false).channels {
            return Err(format(
                "its channels differ from this build's (another version of the messages)"
                    .to_string(),
            ));
        }
        Ok(m)
    }
}

/// The Rust type carried by `channel`.
pub fn type_name(channel: Channel) -> &'static str {
    match channel {
        Channel::Display => "Display",
        Channel::Frames => "FrameHeader + [u8]",
        Channel::Measurement => "Measurement",
        Channel::Setpoint => "Setpoint",
        Channel::Telemetry => "Telemetry",
        Channel::StageTruth => "StageTruth",
        Channel::PlantModel => "PlantModel",
    }
}

/// Size of one message of `channel`, bytes (frames: their header).
pub const fn message_size(channel: Channel) -> usize {
    use std::mem::size_of;
    match channel {
        Channel::Display => size_of::<Display>(),
        Channel::Frames => size_of::<FrameHeader>(),
        Channel::Measurement => size_of::<Measurement>(),
        Channel::Setpoint => size_of::<Setpoint>(),
        Channel::Telemetry => size_of::<Telemetry>(),
        Channel::StageTruth => size_of::<StageTruth>(),
        Channel::PlantModel => size_of::<PlantModel>(),
    }
}

/// What an entry holds.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Kind {
    /// A message of this channel.
    Message(Channel),
    /// The channels published on during the tick.
    Published,
}

impl Kind {
    fn byte(self) -> u8 {
        match self {
            Kind::Message(c) => Channel::ALL.iter().position(|&x| x == c).unwrap_or(0) as u8,
            Kind::Published => PUBLISHED,
        }
    }
}

/// One entry.
#[derive(Debug, Clone, PartialEq)]
pub struct Entry {
    /// The tick it was published in.
    pub tick: u64,
    /// What it is.
    pub kind: Kind,
    /// Its payload.
    pub bytes: Vec<u8>,
}

impl Entry {
    /// The channel mask of a [`Kind::Published`] entry.
    pub fn mask(&self) -> u64 {
        match <[u8; 8]>::try_from(self.bytes.as_slice()) {
            Ok(b) if self.kind == Kind::Published => u64::from_le_bytes(b),
            _ => 0,
        }
    }

    /// A message entry's stamp (every message starts with one).
    pub fn stamp(&self) -> Option<crate::msg::Stamp> {
        let n = std::mem::size_of::<crate::msg::Stamp>();
        match self.kind {
            Kind::Message(_) if self.bytes.len() >= n => {
                Some(bytemuck::pod_read_unaligned(&self.bytes[..n]))
            }
            _ => None,
        }
    }
}

/// Appends entries to `messages.bin`.
pub struct Writer {
    out: BufWriter<std::fs::File>,
    path: PathBuf,
    last_tick: u64,
    /// Entries written.
    pub entries: u64,
    /// Bytes written, headers included.
    pub bytes: u64,
}

impl Writer {
    /// Create `dir/` with its `meta.json` and an empty `messages.bin`.
    pub fn create(dir: &Path, meta: &Meta) -> Result<Writer, RecordError> {
        let io = |path: &Path| {
            let path = path.to_path_buf();
            move |source| RecordError::Io { path, err: source }
        };
        std::fs::create_dir_all(dir).map_err(io(dir))?;
        let mp = dir.join("meta.json");
        let text = serde_json::to_string_pretty(meta).map_err(|e| RecordError::Format {
            path: mp.clone(),
            what: e.to_string(),
        })?;
        std::fs::write(&mp, text).map_err(io(&mp))?;
        let path = dir.join("messages.bin");
        let f = std::fs::File::create(&path).map_err(io(&path))?;
        let mut out = BufWriter::with_capacity(1 << 20, f);
        let mut head = [0u8; 16];
        head[..8].copy_from_slice(&MAGIC);
        head[8..12].copy_from_slice(&VERSION.to_le_bytes());
        out.write_all(&head).map_err(io(&path))?;
        Ok(Writer {
            out,
            path,
            last_tick: 0,
            entries: 0,
            bytes: 16,
        })
    }

    /// Append an entry whose payload is the concatenation of `parts`.
    pub fn write(&mut self, tick: u64, kind: Kind, parts: &[&[u8]]) -> Result<(), RecordError> {
        let len: usize = parts.iter().map(|p| p.len()).sum();
        let mut head = [0u8; 16];
        // A tick never goes back in the file (a late message keeps the latest tick).
        let tick = tick.max(self.last_tick);
        head[..8].copy_from_slice(&tick.to_le_bytes());
        head[8] = kind.byte();
        head[12..16].copy_from_slice(&(len as u32).to_le_bytes());
        let io = |source| RecordError::Io {
            path: self.path.clone(),
            err: source,
        };
        self.out.write_all(&head).map_err(io)?;
        for p in parts {
            self.out.write_all(p).map_err(io)?;
        }
        self.last_tick = tick;
        self.entries += 1;
        self.bytes += 16 + len as u64;
        Ok(())
    }

    /// Push what is buffered to the file (whole entries only reach it in order).
    pub fn flush(&mut self) -> Result<(), RecordError> {
        self.out.flush().map_err(|source| RecordError::Io {
            path: self.path.clone(),
            err: source,
        })
    }
}

/// Reads `messages.bin` entry by entry; every size is checked before it is read.
pub struct Reader {
    inp: BufReader<std::fs::File>,
    path: PathBuf,
    offset: u64,
    index: u64,
    last_tick: u64,
    done: bool,
}

impl Reader {
    /// Open `dir/messages.bin` and check its file header.
    pub fn open(dir: &Path) -> Result<Reader, RecordError> {
        let path = dir.join("messages.bin");
        let f = std::fs::File::open(&path).map_err(|source| RecordError::Io {
            path: path.clone(),
            err: source,
        })?;
        let mut inp = BufReader::with_capacity(1 << 20, f);
        let mut head = [0u8; 16];
        if inp.read_exact(&mut head).is_err() || head[..8] != MAGIC {
            return Err(RecordError::Format {
                path,
                what: "no record file header".to_string(),
            });
        }
        let v = u32::from_le_bytes([head[8], head[9], head[10], head[11]]);
        if v != VERSION {
            return Err(RecordError::Format {
                path,
                what: format!("version {v}, this build reads version {VERSION}"),
            });
        }
        Ok(Reader {
            inp,
            path,
            offset: 16,
            index: 0,
            last_tick: 0,
            done: false,
        })
    }

    /// The next entry; `None` at the end of the file.
    pub fn next_entry(&mut self) -> Result<Option<Entry>, RecordError> {
        if self.done {
            return Ok(None);
        }
        let mut head = [0u8; 16];
        match read_full(&mut self.inp, &mut head) {
            Ok(0) => {
                self.done = true;
                return Ok(None);
            }
            Ok(16) => {}
            Ok(_) => return Err(self.truncated()),
            Err(source) => {
                return Err(RecordError::Io {
                    path: self.path.clone(),
                    err: source,
                })
            }
        }
        let tick = u64::from_le_bytes(head[..8].try_into().expect("8 bytes"));
        let len = u32::from_le_bytes(head[12..16].try_into().expect("4 bytes")) as usize;
        let bad = |what: String| RecordError::Entry {
            path: self.path.clone(),
            index: self.index,
            offset: self.offset,
            what,
        };
        let kind = match head[8] {
            PUBLISHED => Kind::Published,
            i => match Channel::ALL.get(i as usize) {
                Some(&c) => Kind::Message(c),
                None => return Err(bad(format!("unknown kind {i}"))),
            },
        };
        if head[9..12] != [0, 0, 0] {
            return Err(bad("reserved bytes are not zero".to_string()));
        }
        let ok = match kind {
            Kind::Published => len == 8,
            Kind::Message(Channel::Frames) => {
                (message_size(Channel::Frames)..=MAX_FRAME_BYTES).contains(&len)
            }
            Kind::Message(c) => len == message_size(c),
        };
        if !ok {
            return Err(bad(format!("{kind:?} with a payload of {len} bytes")));
        }
        if tick < self.last_tick {
            return Err(bad(format!(
                "tick {tick} after tick {} (ticks never go back)",
                self.last_tick
            )));
        }
        let mut bytes = vec![0u8; len];
        match read_full(&mut self.inp, &mut bytes) {
            Ok(n) if n == len => {}
            Ok(_) => return Err(self.truncated()),
            Err(source) => {
                return Err(RecordError::Io {
                    path: self.path.clone(),
                    err: source,
                })
            }
        }
        self.last_tick = tick;
        self.offset += 16 + len as u64;
        self.index += 1;
        Ok(Some(Entry { tick, kind, bytes }))
    }

    fn truncated(&mut self) -> RecordError {
        self.done = true;
        RecordError::Truncated {
            path: self.path.clone(),
            index: self.index,
            offset: self.offset,
        }
    }
}

/// Read until `buf` is full or the input ends; the bytes read.
fn read_full(r: &mut impl Read, buf: &mut [u8]) -> std::io::Result<usize> {
    let mut n = 0;
    while n < buf.len() {
        match r.read(&mut buf[n..]) {
            Ok(0) => break,
            Ok(k) => n += k,
            Err(e) if e.kind() == std::io::ErrorKind::Interrupted => {}
            Err(e) => return Err(e),
        }
    }
    Ok(n)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::msg::Stamp;

    fn tmp(name: &str) -> PathBuf {
        let d = std::env::temp_dir().join(format!("pxs-rec-{name}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&d);
        d
    }

    fn sample(dir: &Path) -> Vec<Entry> {
        let meta = Meta::new("r1", serde_json::json!({"x": 1}), 1_000_000, true);
        let mut w = Writer::create(dir, &meta).unwrap();
        let sp = Setpoint {
            stamp: Stamp {
                t_ns: 5,
                seq: 3,
                ..Stamp::default()
            },
            x_um: -1.5,
            ..Setpoint::default()
        };
        let hdr = FrameHeader {
            width: 2,
            height: 2,
            ..FrameHeader::default()
        };
        w.write(
            0,
            Kind::Message(Channel::Setpoint),
            &[bytemuck::bytes_of(&sp)],
        )
        .unwrap();
        w.write(
            2,
            Kind::Message(Channel::Frames),
            &[bytemuck::bytes_of(&hdr), &[1, 2, 3, 4]],
        )
        .unwrap();
        w.write(2, Kind::Published, &[&Channel::Frames.bit().to_le_bytes()])
            .unwrap();
        w.flush().unwrap();
        let mut px = bytemuck::bytes_of(&hdr).to_vec();
        px.extend([1, 2, 3, 4]);
        vec![
            Entry {
                tick: 0,
                kind: Kind::Message(Channel::Setpoint),
                bytes: bytemuck::bytes_of(&sp).to_vec(),
            },
            Entry {
                tick: 2,
                kind: Kind::Message(Channel::Frames),
                bytes: px,
            },
            Entry {
                tick: 2,
                kind: Kind::Published,
                bytes: Channel::Frames.bit().to_le_bytes().to_vec(),
            },
        ]
    }

    fn read_all(dir: &Path) -> (Vec<Entry>, Option<RecordError>) {
        let mut r = Reader::open(dir).unwrap();
        let mut v = Vec::new();
        loop {
            match r.next_entry() {
                Ok(Some(e)) => v.push(e),
                Ok(None) => return (v, None),
                Err(e) => return (v, Some(e)),
            }
        }
    }

    #[test]
    fn entries_read_back_as_written() {
        let d = tmp("rt");
        let want = sample(&d);
        let (got, err) = read_all(&d);
        assert!(err.is_none(), "{err:?}");
        assert_eq!(got, want);
        assert_eq!(got[2].mask(), Channel::Frames.bit());
        assert_eq!(got[0].stamp().unwrap().seq, 3);
        let m = Meta::read(&d).unwrap();
        assert!(m.frames);
        assert_eq!(m.tick_ns, 1_000_000);
        let _ = std::fs::remove_dir_all(&d);
    }

    #[test]
    fn a_record_cut_anywhere_reads_its_whole_entries_and_names_the_cut() {
        let d = tmp("cut");
        let want = sample(&d);
        let p = d.join("messages.bin");
        let full = std::fs::read(&p).unwrap();
        let ends: Vec<usize> = want
            .iter()
            .scan(16, |o, e| {
                *o += 16 + e.bytes.len();
                Some(*o)
            })
            .collect();
        for cut in 16..full.len() {
            std::fs::write(&p, &full[..cut]).unwrap();
            let (got, err) = read_all(&d);
            let whole = ends.iter().filter(|&&e| e <= cut).count();
            assert_eq!(got, want[..whole], "cut at {cut}");
            if cut == 16 || ends.contains(&cut) {
                assert!(err.is_none(), "cut at an entry boundary {cut}: {err:?}");
            } else {
                let Some(RecordError::Truncated { index, .. }) = err else {
                    panic!("cut at {cut}: {err:?}");
                };
                assert_eq!(index as usize, whole);
            }
        }
        let _ = std::fs::remove_dir_all(&d);
    }

    #[test]
    fn hostile_entries_are_refused_by_name_without_reading_their_payload() {
        let d = tmp("bad");
        sample(&d);
        let p = d.join("messages.bin");
        let full = std::fs::read(&p).unwrap();
        type Edit = Box<dyn Fn(&mut Vec<u8>)>;
        let cases: [(&str, Edit); 5] = [
            ("unknown kind 9", Box::new(|b: &mut Vec<u8>| b[16 + 8] = 9)),
            (
                "payload of 4000000000 bytes",
                Box::new(|b: &mut Vec<u8>| {
                    b[16 + 12..16 + 16].copy_from_slice(&4_000_000_000u32.to_le_bytes())
                }),
            ),
            ("reserved bytes", Box::new(|b: &mut Vec<u8>| b[16 + 10] = 1)),
            (
                "not a pixelstage record",
                Box::new(|b: &mut Vec<u8>| b[0] = b'X'),
            ),
            (
                "tick 0 after tick 2",
                Box::new(|b: &mut Vec<u8>| {
                    // The third entry's tick set back to 0.
                    let start = 16
                        + 16
                        + message_size(Channel::Setpoint)
                        + 16
                        + message_size(Channel::Frames)
                        + 4;
                    b[start..start + 8].copy_from_slice(&0u64.to_le_bytes());
                }),
            ),
        ];
        for (want, f) in cases {
            let mut b = full.clone();
            f(&mut b);
            std::fs::write(&p, &b).unwrap();
            let msg = match Reader::open(&d) {
                Err(e) => e.to_string(),
                Ok(mut r) => loop {
                    match r.next_entry() {
                        Ok(Some(_)) => continue,
                        Ok(None) => break "no error".to_string(),
                        Err(e) => break e.to_string(),
                    }
                },
            };
            assert!(msg.contains(want), "{want}: {msg}");
            assert!(msg.contains("messages.bin"), "{msg}");
        }
        let _ = std::fs::remove_dir_all(&d);
    }
}
