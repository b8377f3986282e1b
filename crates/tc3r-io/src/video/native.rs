//! H.264 in MP4/MOV: the `mp4` crate parses the boxes, the sample table is rebuilt here
//! with checked arithmetic, samples are read one at a time and decoded by openh264.

use std::collections::VecDeque;
use std::io::{Read, Seek, SeekFrom};
use std::path::{Path, PathBuf};

use openh264::decoder::{DecoderConfig, Flush};
use openh264::formats::YUVSource;
use openh264::OpenH264API;

use super::{i420_to_rgb, Colour, VideoError, MAX_PIXELS};
use crate::image::RgbImage;

/// Something to read an MP4 from: a file, or bytes in memory.
pub(crate) trait ReadSeek: Read + Seek + Send {}
impl<T: Read + Seek + Send> ReadSeek for T {}

/// Backward seeks allowed while the `mp4` crate parses the boxes. A well-formed file needs a
/// handful; the crate loops forever on a child box of size 0 (it "skips" the box by seeking
/// back to its start and reads the same header again), one backward seek per turn, so the
/// budget turns that loop into an error.
const PARSE_BACKWARD_SEEKS: u32 = 4096;

/// The reader the box parser gets: [`PARSE_BACKWARD_SEEKS`] backward seeks, then an error.
struct BoundedSeeks<'a> {
    inner: &'a mut dyn ReadSeek,
    backward_left: u32,
}

impl Read for BoundedSeeks<'_> {
    fn read(&mut self, buf: &mut [u8]) -> std::io::Result<usize> {
        self.inner.read(buf)
    }
}

impl Seek for BoundedSeeks<'_> {
    fn seek(&mut self, pos: SeekFrom) -> std::io::Result<u64> {
        let here = self.inner.stream_position()?;
        let target = match pos {
            SeekFrom::Start(x) => Some(x),
            SeekFrom::Current(d) => here.checked_add_signed(d),
            SeekFrom::End(_) => None,
        };
        if target.is_some_and(|t| t < here) {
            if self.backward_left == 0 {
                return Err(std::io::Error::new(
                    std::io::ErrorKind::InvalidData,
                    "the boxes do not advance (a box of size 0 inside another)",
                ));
            }
            self.backward_left -= 1;
        }
        self.inner.seek(pos)
    }
}

/// What an ISO media file holds.
pub(crate) enum Probe {
    /// H.264 that this module decodes.
    H264(Box<Mp4Decoder>),
    /// A video track of another codec (named), or one this module does not read
    /// (fragmented MP4): for ffmpeg.
    Other(String),
}

/// One sample of the video track, in decode order.
struct Sample {
    offset: u64,
    size: u32,
    /// Presentation time in track timescale units.
    cts: i64,
}

/// The H.264 track of an MP4 file, decoded as frames are asked for.
pub(crate) struct Mp4Decoder {
    path: PathBuf,
    reader: Box<dyn ReadSeek>,
    file_len: u64,
    samples: Vec<Sample>,
    /// Display-order index of each decode-order sample.
    display_of: Vec<usize>,
    timescale: u32,
    /// NAL length field size (1, 2 or 4 bytes).
    len_size: usize,
    /// SPS and PPS as Annex B, fed before the first sample.
    headers: Vec<u8>,
    decoder: openh264::decoder::Decoder,
    /// Next decode-order sample to feed.
    fed: usize,
    /// Display indices of the samples fed and not yet out of the decoder, in display order.
    pending: std::collections::BTreeSet<usize>,
    /// Frames flushed at the end of the stream, converted, in display order.
    flushed: VecDeque<(usize, RgbImage)>,
    flushed_all: bool,
    width: u32,
    height: u32,
    rotation: u32,
    colour: Colour,
    buf: Vec<u8>,
}

fn container(path: &Path, detail: impl std::fmt::Display) -> VideoError {
    VideoError::Container {
        path: path.to_path_buf(),
        detail: detail.to_string(),
    }
}

/// Clockwise degrees of a track header matrix that is a pure rotation (16.16 fixed point),
/// else 0.
fn rotation_of([a, b, c, d]: [i32; 4]) -> u32 {
    let s = |x: i32| x.signum();
    match (s(a), s(b), s(c), s(d)) {
        (0, 1, -1, 0) => 90,
        (-1, 0, 0, -1) => 180,
        (0, -1, 1, 0) => 270,
        _ => 0,
    }
}

/// The handler and first sample entry four-cc of each track, read from the raw boxes (for
/// codecs the `mp4` crate does not name). Total on any bytes: sizes are checked, at most
/// 6 levels deep.
fn track_codecs(r: &mut dyn ReadSeek, len: u64) -> Vec<([u8; 4], [u8; 4])> {
    fn header(r: &mut dyn ReadSeek, end: u64) -> Option<([u8; 4], u64, u64)> {
        let start = r.stream_position().ok()?;
        let mut h = [0u8; 8];
        r.read_exact(&mut h).ok()?;
        let size32 = u32::from_be_bytes([h[0], h[1], h[2], h[3]]) as u64;
        let name = [h[4], h[5], h[6], h[7]];
        let (size, body) = match size32 {
            0 => (end.checked_sub(start)?, start + 8),
            1 => {
                let mut l = [0u8; 8];
                r.read_exact(&mut l).ok()?;
                (u64::from_be_bytes(l), start + 16)
            }
            s => (s, start + 8),
        };
        let box_end = start.checked_add(size)?;
        (box_end <= end && box_end >= body).then_some((name, body, box_end))
    }
    fn walk(r: &mut dyn ReadSeek, from: u64, end: u64, depth: u32, out: &mut Vec<([u8; 4], [u8; 4])>) -> Option<()> {
        let mut pos = from;
        let mut handler = *b"????";
        while pos + 8 <= end {
            r.seek(SeekFrom::Start(pos)).ok()?;
            let (name, body, box_end) = header(r, end)?;
            match &name {
                b"moov" | b"mdia" | b"minf" | b"stbl" if depth < 6 => walk(r, body, box_end, depth + 1, out)?,
                b"trak" if depth < 6 => {
                    let n = out.len();
                    walk(r, body, box_end, depth + 1, out)?;
                    if out.len() == n {
                        out.push((*b"????", *b"????"));
                    }
                }
                b"hdlr" => {
                    let mut b = [0u8; 12];
                    r.read_exact(&mut b).ok()?;
                    handler = [b[8], b[9], b[10], b[11]];
                    if let Some(last) = out.last_mut().filter(|l| l.0 == *b"????") {
                        last.0 = handler;
                    }
                }
                b"stsd" => {
                    let mut b = [0u8; 16];
                    r.read_exact(&mut b).ok()?;
                    out.push((handler, [b[12], b[13], b[14], b[15]]));
                }
                _ => {}
            }
            pos = box_end;
        }
        Some(())
    }
    let mut out = Vec::new();
    let _ = walk(r, 0, len, 0, &mut out);
    out
}

fn fourcc_name(c: &[u8; 4]) -> String {
    let name = String::from_utf8_lossy(c).trim().to_string();
    match &c[..] {
        b"hvc1" | b"hev1" => "hevc (H.265)".into(),
        b"av01" => "av1".into(),
        b"vp09" => "vp9".into(),
        b"vp08" => "vp8".into(),
        b"avc3" => "h264 (avc3, parameter sets in band)".into(),
        b"mp4v" => "mpeg4 (part 2)".into(),
        b"ap4h" | b"apch" | b"apcn" | b"apcs" | b"apco" => format!("prores ({name})"),
        _ => format!("'{name}'"),
    }
}

/// Bits of an H.264 NAL unit's payload (emulation prevention bytes removed); every read
/// is checked (`None` past the end).
struct Bits {
    b: Vec<u8>,
    pos: usize,
}

impl Bits {
    fn new(nal: &[u8]) -> Bits {
        let mut b = Vec::with_capacity(nal.len());
        let mut zeros = 0;
        for &x in nal {
            if zeros >= 2 && x == 3 {
                zeros = 0;
                continue;
            }
            zeros = if x == 0 { zeros + 1 } else { 0 };
            b.push(x);
        }
        Bits { b, pos: 0 }
    }
    fn bit(&mut self) -> Option<u32> {
        let byte = *self.b.get(self.pos / 8)?;
        let v = (byte >> (7 - self.pos % 8)) & 1;
        self.pos += 1;
        Some(v as u32)
    }
    fn bits(&mut self, n: u32) -> Option<u32> {
        (0..n).try_fold(0u32, |a, _| Some((a << 1) | self.bit()?))
    }
    /// Exp-Golomb, at most 31 leading zeros.
    fn ue(&mut self) -> Option<u32> {
        let mut zeros = 0;
        while self.bit()? == 0 {
            zeros += 1;
            if zeros > 31 {
                return None;
            }
        }
        Some(((1u64 << zeros) - 1 + self.bits(zeros)? as u64).min(u32::MAX as u64) as u32)
    }
    fn se(&mut self) -> Option<i64> {
        let k = self.ue()? as i64;
        Some(if k % 2 == 1 { (k + 1) / 2 } else { -(k / 2) })
    }
}

/// The `matrix_coefficients` of an SPS's VUI (`None`: not signalled or unreadable).
fn sps_matrix(sps: &[u8]) -> Option<u8> {
    let mut r = Bits::new(sps.get(1..)?);
    let profile = r.bits(8)?;
    r.bits(16)?; // constraint flags, level
    r.ue()?; // sps id
    if [100, 110, 122, 244, 44, 83, 86, 118, 128, 138, 139, 134, 135].contains(&profile) {
        let chroma = r.ue()?;
        if chroma == 3 {
            r.bit()?;
        }
        r.ue()?;
        r.ue()?;
        r.bit()?;
        if r.bit()? == 1 {
            for i in 0..if chroma == 3 { 12 } else { 8 } {
                if r.bit()? == 1 {
                    let (mut last, mut next) = (8i64, 8i64);
                    for _ in 0..if i < 6 { 16 } else { 64 } {
                        if next != 0 {
                            next = (last + r.se()? + 256).rem_euclid(256);
                        }
                        if next != 0 {
                            last = next;
                        }
                    }
                }
            }
        }
    }
    r.ue()?; // log2_max_frame_num
    match r.ue()? {
        0 => {
            r.ue()?;
        }
        1 => {
            r.bit()?;
            r.se()?;
            r.se()?;
            for _ in 0..r.ue()?.min(256) {
                r.se()?;
            }
        }
        _ => {}
    }
    r.ue()?; // max_num_ref_frames
    r.bit()?;
    r.ue()?;
    r.ue()?;
    if r.bit()? == 0 {
        r.bit()?;
    }
    r.bit()?;
    if r.bit()? == 1 {
        for _ in 0..4 {
            r.ue()?;
        }
    }
    if r.bit()? == 0 {
        return None; // no VUI
    }
    if r.bit()? == 1 && r.bits(8)? == 255 {
        r.bits(32)?;
    }
    if r.bit()? == 1 {
        r.bit()?;
    }
    if r.bit()? == 0 {
        return None; // no video signal type
    }
    r.bits(4)?; // video_format, full range
    if r.bit()? == 0 {
        return None;
    }
    r.bits(16)?; // primaries, transfer
    Some(r.bits(8)? as u8)
}

/// Parse an ISO media file and set up the decoder when its video is H.264.
pub(crate) fn probe<R: Read + Seek + Send + 'static>(reader: R, len: u64, path: &Path) -> Result<Probe, VideoError> {
    let mut reader: Box<dyn ReadSeek> = Box::new(reader);
    reader.seek(SeekFrom::Start(0)).map_err(|e| VideoError::io(path, e))?;
    // The mp4 crate has unwraps on some malformed inputs: a panic there is a corrupt file.
    let parsed = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
        let bounded = BoundedSeeks {
            inner: &mut *reader,
            backward_left: PARSE_BACKWARD_SEEKS,
        };
        mp4::Mp4Reader::read_header(bounded, len).map(|r| (r.moov, !r.moofs.is_empty()))
    }));
    let (moov, fragmented) = match parsed {
        Ok(Ok(m)) => m,
        Ok(Err(mp4::Error::IoError(e))) if e.kind() == std::io::ErrorKind::UnexpectedEof => {
            return Err(VideoError::Truncated {
                path: path.to_path_buf(),
                detail: format!("the file ends inside a box ({len} bytes)"),
            })
        }
        Ok(Err(mp4::Error::InvalidData(m))) if m.contains("larger size than it") => {
            return Err(VideoError::Truncated {
                path: path.to_path_buf(),
                detail: format!("a box runs past the end of the {len}-byte file"),
            })
        }
        Ok(Err(e)) => return Err(container(path, e)),
        Err(_) => return Err(container(path, "malformed boxes")),
    };
    let codecs = track_codecs(&mut *reader, len);
    let video: Vec<_> = moov
        .traks
        .iter()
        .filter(|t| t.mdia.hdlr.handler_type == mp4::FourCC::from(*b"vide"))
        .collect();
    let Some(trak) = video
        .iter()
        .find(|t| t.mdia.minf.stbl.stsd.avc1.is_some())
        .or(video.first())
    else {
        let tracks = moov
            .traks
            .iter()
            .map(|t| format!("'{}'", t.mdia.hdlr.handler_type))
            .collect::<Vec<_>>()
            .join(", ");
        return Err(VideoError::NoVideoTrack {
            path: path.to_path_buf(),
            tracks: if tracks.is_empty() { "none".into() } else { tracks },
        });
    };
    let Some(avc1) = &trak.mdia.minf.stbl.stsd.avc1 else {
        let c = codecs
            .iter()
            .find(|(h, _)| h == b"vide")
            .map_or_else(|| "an unknown video codec".into(), |(_, c)| fourcc_name(c));
        return Ok(Probe::Other(c));
    };
    if fragmented {
        return Ok(Probe::Other("h264 (fragmented MP4)".into()));
    }
    let stbl = &trak.mdia.minf.stbl;
    let tables = Tables {
        sample_size: stbl.stsz.sample_size,
        count: stbl.stsz.sample_count,
        sizes: &stbl.stsz.sample_sizes,
        chunks: match (&stbl.stco, &stbl.co64) {
            (Some(s), _) => s.entries.iter().map(|&o| o as u64).collect(),
            (None, Some(c)) => c.entries.clone(),
            (None, None) => return Err(container(path, "no chunk offsets (stco/co64)")),
        },
        stsc: stbl
            .stsc
            .entries
            .iter()
            .map(|e| (e.first_chunk, e.samples_per_chunk))
            .collect(),
        stts: stbl
            .stts
            .entries
            .iter()
            .map(|e| (e.sample_count, e.sample_delta))
            .collect(),
        ctts: stbl
            .ctts
            .as_ref()
            .map(|c| c.entries.iter().map(|e| (e.sample_count, e.sample_offset)).collect())
            .unwrap_or_default(),
    };
    let m = &trak.tkhd.matrix;
    let track = Track {
        timescale: trak.mdia.mdhd.timescale,
        width: avc1.width,
        height: avc1.height,
        length_size_minus_one: avc1.avcc.length_size_minus_one,
        parameter_sets: avc1
            .avcc
            .sequence_parameter_sets
            .iter()
            .chain(&avc1.avcc.picture_parameter_sets)
            .map(|n| n.bytes.as_slice())
            .collect(),
        matrix: [m.a, m.b, m.c, m.d],
        samples: sample_table(&tables, len, path)?,
    };
    Mp4Decoder::new(path, reader, len, track).map(|d| Probe::H264(Box::new(d)))
}

/// The sample tables of the video track, as the boxes give them.
struct Tables<'a> {
    sample_size: u32,
    count: u32,
    sizes: &'a [u32],
    chunks: Vec<u64>,
    /// (first chunk, samples per chunk)
    stsc: Vec<(u32, u32)>,
    /// (sample count, delta)
    stts: Vec<(u32, u32)>,
    /// (sample count, composition offset)
    ctts: Vec<(u32, i32)>,
}

/// What the decoder needs of the H.264 track.
struct Track<'a> {
    timescale: u32,
    width: u16,
    height: u16,
    length_size_minus_one: u8,
    /// SPS then PPS NAL units.
    parameter_sets: Vec<&'a [u8]>,
    /// a, b, c, d of the track header matrix.
    matrix: [i32; 4],
    samples: Vec<Sample>,
}

/// The YUV to RGB matrix of a stream: BT.709 where its SPS says so (matrix_coefficients 1),
/// else BT.601 (what unsignalled video is taken as).
fn colour_of(parameter_sets: &[&[u8]]) -> Colour {
    let sps = parameter_sets.iter().find(|n| n.first().is_some_and(|b| b & 0x1f == 7));
    match sps.and_then(|s| sps_matrix(s)) {
        Some(1) => Colour::Bt709,
        _ => Colour::Bt601,
    }
}

/// The samples of `trak` in decode order: offsets from the chunk table, sizes, and
/// presentation times, every sum checked and every sample inside the file.
fn sample_table(tb: &Tables<'_>, len: u64, path: &Path) -> Result<Vec<Sample>, VideoError> {
    let bad = |m: String| container(path, m);
    let count = tb.count as usize;
    // A video sample holds at least a NAL length and header: this bounds the table by the file.
    if count as u64 > len / 5 {
        return Err(bad(format!("{count} samples cannot fit in {len} bytes")));
    }
    if tb.sample_size == 0 && tb.sizes.len() < count {
        return Err(bad(format!("stsz lists {} sizes for {count} samples", tb.sizes.len())));
    }
    let chunks = &tb.chunks;
    let mut samples = Vec::with_capacity(count);
    let stsc = &tb.stsc;
    'outer: for (j, &(first, per_chunk)) in stsc.iter().enumerate() {
        let first = first as usize;
        let last = stsc.get(j + 1).map_or(chunks.len() + 1, |n| n.0 as usize);
        if first == 0 || last < first || per_chunk == 0 {
            return Err(bad(format!("stsc entry {j} is inconsistent")));
        }
        for c in first..last.min(chunks.len() + 1) {
            let mut off = chunks[c - 1];
            for _ in 0..per_chunk {
                if samples.len() == count {
                    break 'outer;
                }
                let k = samples.len();
                let size = if tb.sample_size > 0 {
                    tb.sample_size
                } else {
                    tb.sizes[k]
                };
                let end = off
                    .checked_add(size as u64)
                    .filter(|&e| e <= len)
                    .ok_or_else(|| VideoError::Truncated {
                        path: path.to_path_buf(),
                        detail: format!(
                            "sample {k} ({size} bytes at offset {off}) lies past the end of the {len}-byte file"
                        ),
                    })?;
                samples.push(Sample {
                    offset: off,
                    size,
                    cts: 0,
                });
                off = end;
            }
        }
    }
    if samples.len() < count {
        return Err(bad(format!(
            "the chunk table holds {} of {count} samples",
            samples.len()
        )));
    }
    let mut dts: i64 = 0;
    let mut k = 0;
    for &(n, delta) in &tb.stts {
        for _ in 0..n {
            if k == count {
                break;
            }
            samples[k].cts = dts;
            dts = dts
                .checked_add(delta as i64)
                .ok_or_else(|| bad("stts times overflow".into()))?;
            k += 1;
        }
    }
    if k < count {
        return Err(bad(format!("stts gives times for {k} of {count} samples")));
    }
    let mut k = 0;
    for &(n, offset) in &tb.ctts {
        for _ in 0..n {
            if k == count {
                break;
            }
            samples[k].cts = samples[k]
                .cts
                .checked_add(offset as i64)
                .ok_or_else(|| bad("ctts offsets overflow".into()))?;
            k += 1;
        }
    }
    Ok(samples)
}

impl Mp4Decoder {
    fn new(path: &Path, reader: Box<dyn ReadSeek>, file_len: u64, track: Track<'_>) -> Result<Self, VideoError> {
        let timescale = track.timescale;
        if timescale == 0 {
            return Err(container(path, "the video track's timescale is 0"));
        }
        let (w, h) = (track.width as u64, track.height as u64);
        if w == 0 || h == 0 || w * h > MAX_PIXELS {
            return Err(VideoError::FrameSize {
                path: path.to_path_buf(),
                width: w,
                height: h,
                detail: format!("must be between 1 and {MAX_PIXELS} pixels"),
            });
        }
        let len_size = track.length_size_minus_one as usize % 4 + 1;
        if len_size == 3 {
            return Err(container(path, "avcC NAL length size 3 is not allowed"));
        }
        let mut headers = Vec::new();
        for n in &track.parameter_sets {
            headers.extend_from_slice(&[0, 0, 0, 1]);
            headers.extend_from_slice(n);
        }
        let samples = track.samples;
        let mut order: Vec<usize> = (0..samples.len()).collect();
        order.sort_by_key(|&i| (samples[i].cts, i));
        let mut display_of = vec![0; samples.len()];
        for (d, &i) in order.iter().enumerate() {
            display_of[i] = d;
        }
        let rotation = rotation_of(track.matrix);
        let colour = colour_of(&track.parameter_sets);
        let (width, height) = if rotation % 180 == 90 { (h, w) } else { (w, h) };
        Ok(Mp4Decoder {
            path: path.to_path_buf(),
            reader,
            file_len,
            samples,
            display_of,
            timescale,
            len_size,
            headers,
            decoder: new_decoder(path)?,
            fed: 0,
            pending: Default::default(),
            flushed: VecDeque::new(),
            flushed_all: false,
            width: width as u32,
            height: height as u32,
            rotation,
            colour,
            buf: Vec::new(),
        })
    }

    /// Presentation times (seconds) in display order, from the first frame's.
    pub(crate) fn times(&self) -> Vec<f64> {
        let mut c: Vec<i64> = self.samples.iter().map(|s| s.cts).collect();
        c.sort_unstable();
        let t0 = c.first().copied().unwrap_or(0);
        c.iter().map(|&t| (t - t0) as f64 / self.timescale as f64).collect()
    }
    pub(crate) fn width(&self) -> u32 {
        self.width
    }
    pub(crate) fn height(&self) -> u32 {
        self.height
    }
    pub(crate) fn rotation(&self) -> u32 {
        self.rotation
    }
    pub(crate) fn colour(&self) -> Colour {
        self.colour
    }

    fn decode_err(&self, sample: usize, detail: impl std::fmt::Display) -> VideoError {
        VideoError::Decode {
            path: self.path.clone(),
            sample,
            detail: detail.to_string(),
        }
    }

    /// Sample `k` as Annex B NAL units (start codes instead of length fields) in `self.buf`.
    fn load_sample(&mut self, k: usize) -> Result<(), VideoError> {
        let s = &self.samples[k];
        let (off, size) = (s.offset, s.size as usize);
        let mut raw = Vec::new();
        raw.try_reserve_exact(size).map_err(|e| self.decode_err(k, e))?;
        raw.resize(size, 0);
        self.reader
            .seek(SeekFrom::Start(off))
            .and_then(|_| self.reader.read_exact(&mut raw))
            .map_err(|e| match e.kind() {
                std::io::ErrorKind::UnexpectedEof => VideoError::Truncated {
                    path: self.path.clone(),
                    detail: format!("sample {k} past the end of the {}-byte file", self.file_len),
                },
                _ => VideoError::io(&self.path, e),
            })?;
        self.buf.clear();
        if k == 0 {
            self.buf.extend_from_slice(&self.headers);
        }
        let mut p = 0;
        while p < raw.len() {
            let n = self.len_size;
            let nal_len = raw
                .get(p..p + n)
                .map(|b| b.iter().fold(0usize, |a, &x| (a << 8) | x as usize))
                .ok_or_else(|| self.decode_err(k, "a NAL length field runs past the sample"))?;
            let start = p + n;
            let end = start
                .checked_add(nal_len)
                .filter(|&e| e <= raw.len())
                .ok_or_else(|| self.decode_err(k, format!("a {nal_len}-byte NAL unit runs past the sample")))?;
            self.buf.extend_from_slice(&[0, 0, 0, 1]);
            self.buf.extend_from_slice(&raw[start..end]);
            p = end;
        }
        Ok(())
    }

    /// The frame at display index `want`; calls ask for non-decreasing indices.
    pub(crate) fn frame(&mut self, want: usize) -> Result<RgbImage, VideoError> {
        loop {
            while let Some((d, _)) = self.flushed.front() {
                if *d < want {
                    self.flushed.pop_front();
                } else if *d == want {
                    return Ok(self.flushed.pop_front().expect("front").1);
                } else {
                    return Err(self.missing(want));
                }
            }
            if self.fed == self.samples.len() {
                if self.flushed_all {
                    return Err(self.missing(want));
                }
                self.flush(want)?;
                continue;
            }
            let k = self.fed;
            self.load_sample(k)?;
            self.fed += 1;
            self.pending.insert(self.display_of[k]);
            let (rotation, colour, path) = (self.rotation, self.colour, self.path.clone());
            let out = self.decoder.decode(&self.buf).map_err(|e| VideoError::Decode {
                path: path.clone(),
                sample: k,
                detail: e.to_string(),
            })?;
            let Some(pic) = out else { continue };
            let d = self.pending.pop_first().expect("a sample was fed");
            if d == want {
                return convert(&pic, rotation, colour, &path);
            }
            if d > want {
                return Err(self.missing(want));
            }
        }
    }

    /// Drain the decoder's reordering buffer at the end of the stream.
    fn flush(&mut self, want: usize) -> Result<(), VideoError> {
        self.flushed_all = true;
        let (rotation, colour, path) = (self.rotation, self.colour, self.path.clone());
        let last = self.samples.len().saturating_sub(1);
        let pics = self.decoder.flush_remaining().map_err(|e| VideoError::Decode {
            path: path.clone(),
            sample: last,
            detail: e.to_string(),
        })?;
        for pic in pics {
            let Some(d) = self.pending.pop_first() else { break };
            if d >= want {
                self.flushed.push_back((d, convert(&pic, rotation, colour, &path)?));
            }
        }
        Ok(())
    }

    fn missing(&self, want: usize) -> VideoError {
        VideoError::Decode {
            path: self.path.clone(),
            sample: self.fed.saturating_sub(1),
            detail: format!(
                "the decoder gave no picture for frame {want} (display order) of {}",
                self.samples.len()
            ),
        }
    }
}

fn new_decoder(path: &Path) -> Result<openh264::decoder::Decoder, VideoError> {
    let cfg = DecoderConfig::new().flush_after_decode(Flush::NoFlush);
    openh264::decoder::Decoder::with_api_config(OpenH264API::from_source(), cfg).map_err(|e| VideoError::Decode {
        path: path.to_path_buf(),
        sample: 0,
        detail: format!("cannot start the decoder: {e}"),
    })
}

fn convert(
    pic: &openh264::decoder::DecodedYUV<'_>,
    rotation: u32,
    colour: Colour,
    path: &Path,
) -> Result<RgbImage, VideoError> {
    let (w, h) = pic.dimensions();
    let (sy, su, sv) = pic.strides();
    let (y, u, v) = (pic.y(), pic.u(), pic.v());
    let (cw, ch) = (w.div_ceil(2), h.div_ceil(2));
    let fits = |plane: &[u8], stride: usize, pw: usize, ph: usize| {
        stride >= pw && ph.checked_sub(1).is_none_or(|r| r * stride + pw <= plane.len())
    };
    if w == 0
        || h == 0
        || (w as u64 * h as u64) > MAX_PIXELS
        || !fits(y, sy, w, h)
        || !fits(u, su, cw, ch)
        || !fits(v, sv, cw, ch)
    {
        return Err(VideoError::FrameSize {
            path: path.to_path_buf(),
            width: w as u64,
            height: h as u64,
            detail: "the decoder returned planes that do not match the picture size".into(),
        });
    }
    Ok(i420_to_rgb((y, u, v), (sy, su, sv), w, h, rotation, colour))
}

/// Decode every frame `opts` selects from MP4 bytes in memory, natively (H.264 only):
/// the entry the fuzz targets drive. Other codecs give [`VideoError::Container`].
pub fn read_mp4_bytes(
    bytes: Vec<u8>,
    opts: &super::VideoOptions,
    name: &Path,
) -> Result<Vec<super::VideoFrame>, VideoError> {
    let len = bytes.len() as u64;
    match probe(std::io::Cursor::new(bytes), len, name)? {
        Probe::Other(c) => Err(container(name, format!("{c}: only H.264 is decoded without ffmpeg"))),
        Probe::H264(mut dec) => {
            let pts = dec.times();
            let sel = super::select_frames(&pts, opts, name)?;
            let mut out = Vec::with_capacity(sel.len().min(1024));
            for &i in &sel {
                let image = match out.last() {
                    Some(super::VideoFrame { index, image, .. }) if *index == i => image.clone(),
                    _ => dec.frame(i)?,
                };
                out.push(super::VideoFrame {
                    image,
                    index: i,
                    time: pts[i],
                });
            }
            Ok(out)
        }
    }
}
