//! `--csv`: a header line, then one row per (decimated) sample of the selected fields.
//!
//! Numbers are written with Rust's shortest round-trip formatting, so a reader parses back
//! exactly the f64 the loop published (integers print without a fraction).

use std::io::{self, Write};

use crate::telemetry::TelemetrySample;

use super::select;
use super::source::Sink;

/// Whether the stream wants more samples.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Flow {
    More,
    /// `--count` rows were written.
    Done,
}

/// CSV rows of the selected fields to `out`.
pub struct CsvStream<W: Write> {
    out: W,
    fields: Vec<usize>,
    every: u64,
    count: Option<u64>,
    seen: u64,
    written: u64,
}

impl<W: Write> CsvStream<W> {
    /// `every`: write one sample of each `every` received (1: all; 0 is taken as 1);
    /// `count`: stop after this many rows.
    pub fn new(out: W, fields: Vec<usize>, every: u64, count: Option<u64>) -> Self {
        Self { out, fields, every: every.max(1), count, seen: 0, written: 0 }
    }

    pub fn write_header(&mut self) -> io::Result<()> {
        writeln!(self.out, "{}", select::header(&self.fields))
    }

    /// Takes one received sample; writes it if decimation says so.
    pub fn push(&mut self, s: &TelemetrySample) -> io::Result<Flow> {
        if self.count.is_some_and(|n| self.written >= n) {
            return Ok(Flow::Done);
        }
        let take = self.seen % self.every == 0;
        self.seen += 1;
        if take {
            write_row(&mut self.out, &self.fields, s)?;
            self.written += 1;
        }
        Ok(if self.count.is_some_and(|n| self.written >= n) { Flow::Done } else { Flow::More })
    }

    pub fn flush(&mut self) -> io::Result<()> {
        self.out.flush()
    }

    /// Rows written so far.
    pub fn written(&self) -> u64 {
        self.written
    }
}

impl<W: Write> Sink for CsvStream<W> {
    fn sample(&mut self, s: &TelemetrySample) -> io::Result<std::ops::ControlFlow<()>> {
        Ok(match self.push(s)? {
            Flow::More => std::ops::ControlFlow::Continue(()),
            Flow::Done => std::ops::ControlFlow::Break(()),
        })
    }
    fn drained(&mut self) -> io::Result<()> {
        self.flush()
    }
}

/// One row of `fields` of `s`, with a newline.
pub fn write_row<W: Write + ?Sized>(
    out: &mut W,
    fields: &[usize],
    s: &TelemetrySample,
) -> io::Result<()> {
    for (k, &i) in fields.iter().enumerate() {
        if k > 0 {
            out.write_all(b",")?;
        }
        write!(out, "{}", s.value(i))?;
    }
    out.write_all(b"\n")
}

/// A reader closed the pipe (`ehs-tap --csv | head`): the end of the stream, not an error.
pub fn is_broken_pipe(e: &io::Error) -> bool {
    e.kind() == io::ErrorKind::BrokenPipe
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::tap::select::parse_fields;

    fn sample(k: u64) -> TelemetrySample {
        TelemetrySample {
            cycle: k,
            yd_m: k as f64 * 1e-3,
            e_m: -(k as f64) * 0.1e-6,
            state: 2,
            ..Default::default()
        }
    }

    #[test]
    fn header_and_rows_round_trip_the_values() {
        let mut out = Vec::new();
        let mut s =
            CsvStream::new(&mut out, parse_fields("cycle,yd_m,e_m,state").unwrap(), 1, None);
        s.write_header().unwrap();
        for k in 0..3 {
            assert_eq!(s.push(&sample(k)).unwrap(), Flow::More);
        }
        let text = String::from_utf8(out).unwrap();
        let lines: Vec<&str> = text.lines().collect();
        assert_eq!(lines[0], "cycle,yd_m,e_m,state");
        assert_eq!(lines[1], "0,0,-0,2");
        for (k, line) in lines[1..].iter().enumerate() {
            let v: Vec<f64> = line.split(',').map(|x| x.parse().unwrap()).collect();
            let want = sample(k as u64);
            assert_eq!(v, [k as f64, want.yd_m, want.e_m, 2.0], "row {k}: {line}");
        }
    }

    #[test]
    fn every_decimates_and_count_stops() {
        let mut out = Vec::new();
        let mut s = CsvStream::new(&mut out, vec![0], 10, Some(3));
        let mut flows = Vec::new();
        for k in 0..100 {
            flows.push(s.push(&sample(k)).unwrap());
            if flows.last() == Some(&Flow::Done) {
                break;
            }
        }
        assert_eq!(s.written(), 3);
        assert_eq!(flows.len(), 21, "done at the third row, sample 20");
        assert_eq!(String::from_utf8(out).unwrap(), "0\n10\n20\n");
    }

    #[test]
    fn a_closed_pipe_is_reported_as_broken_pipe() {
        struct Closed;
        impl Write for Closed {
            fn write(&mut self, _: &[u8]) -> io::Result<usize> {
                Err(io::ErrorKind::BrokenPipe.into())
            }
            fn flush(&mut self) -> io::Result<()> {
                Ok(())
            }
        }
        let mut s = CsvStream::new(Closed, vec![0], 1, None);
        let e = s.push(&sample(1)).unwrap_err();
        assert!(is_broken_pipe(&e));
        assert!(!is_broken_pipe(&io::Error::other("disk full")));
    }
}
