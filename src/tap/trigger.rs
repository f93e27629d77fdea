//! A triggered capture like an oscilloscope's: watch one field, and when it crosses a level
//! on the chosen edge keep the `pre` samples before the crossing (from a fixed ring) and
//! `post` samples from the crossing on. The crossing sample is the first post sample, so a
//! full capture has `pre + post` samples with the crossing at index `pre`; if fewer than
//! `pre` samples came before the crossing, all of them are kept and the crossing sits at
//! their count. Single-shot, or re-armed after every capture. With a hysteresis (a scope's
//! noise reject) a rising edge fires only once the signal has been below `level - hysteresis`
//! since the last rising edge, a falling one once it has been above `level + hysteresis`: noise
//! around the level does not fire a re-armed trigger over and over.
//!
//! Pure logic; [`write_capture`] saves a capture as CSV.

use std::collections::VecDeque;
use std::io::{self, Write};
use std::path::Path;

use crate::telemetry::{TelemetrySample, FIELDS};

use super::{csv_stream::write_row, select};

/// Which crossings of the level fire.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Edge {
    /// From below the level to at or above it.
    Rising,
    /// From above the level to at or below it.
    Falling,
    Either,
}

impl std::str::FromStr for Edge {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "rising" => Ok(Self::Rising),
            "falling" => Ok(Self::Falling),
            "either" => Ok(Self::Either),
            _ => Err(format!("edge {s:?}: expected rising, falling or either")),
        }
    }
}

/// What to trigger on and how much to keep.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TriggerSpec {
    /// Index into [`FIELDS`].
    pub field: usize,
    pub level: f64,
    pub edge: Edge,
    /// Band around the level the signal must leave before the next edge fires (>= 0; 0: every
    /// crossing counts).
    pub hysteresis: f64,
    /// Samples kept before the crossing.
    pub pre: usize,
    /// Samples kept from the crossing on (at least 1: the crossing itself).
    pub post: usize,
    /// Arm again after each capture (else stop after the first).
    pub rearm: bool,
}

impl TriggerSpec {
    pub fn validate(&self) -> Result<(), String> {
        if self.field >= FIELDS.len() {
            return Err(format!("trigger field index {} out of range", self.field));
        }
        if !self.level.is_finite() {
            return Err(format!("--level {}: must be a finite number", self.level));
        }
        if !(self.hysteresis.is_finite() && self.hysteresis >= 0.0) {
            return Err(format!("--hysteresis {}: must be a finite number >= 0", self.hysteresis));
        }
        if self.post == 0 {
            return Err("--post must be at least 1 (the crossing sample)".into());
        }
        Ok(())
    }
}

/// One finished capture.
#[derive(Debug, Clone, PartialEq)]
pub struct Capture {
    pub samples: Vec<TelemetrySample>,
    /// Index of the crossing sample in `samples`.
    pub trigger_index: usize,
}

impl Capture {
    /// The sample at the crossing.
    pub fn trigger_sample(&self) -> &TelemetrySample {
        &self.samples[self.trigger_index]
    }
}

#[derive(Debug)]
enum Phase {
    Armed,
    Capturing(Capture),
    Stopped,
}

/// The trigger's state machine; feed it every received sample in order.
#[derive(Debug)]
pub struct Trigger {
    spec: TriggerSpec,
    /// The last `pre` samples (capacity fixed at `pre`, never grows).
    ring: VecDeque<TelemetrySample>,
    /// Below `level - hysteresis` since the last rising edge / above `level + hysteresis`
    /// since the last falling one (NaN arms nothing and fires nothing).
    armed_low: bool,
    armed_high: bool,
    phase: Phase,
    captures: u64,
}

impl Trigger {
    pub fn new(spec: TriggerSpec) -> Self {
        Self {
            spec,
            ring: VecDeque::with_capacity(spec.pre),
            armed_low: false,
            armed_high: false,
            phase: Phase::Armed,
            captures: 0,
        }
    }

    pub fn spec(&self) -> &TriggerSpec {
        &self.spec
    }

    /// Captures finished so far.
    pub fn captures(&self) -> u64 {
        self.captures
    }

    /// True once a single-shot trigger has its capture.
    pub fn is_stopped(&self) -> bool {
        matches!(self.phase, Phase::Stopped)
    }

    /// True while post-trigger samples are being collected.
    pub fn is_capturing(&self) -> bool {
        matches!(self.phase, Phase::Capturing(_))
    }

    /// Whether `v` is an edge, and the arming it leaves. Tracked for every sample, also while
    /// capturing. With hysteresis 0 this is a crossing between consecutive samples (the
    /// tests' `crosses`).
    fn edge(&mut self, v: f64) -> bool {
        let (l, h) = (self.spec.level, self.spec.hysteresis);
        let rising = self.armed_low && v >= l;
        let falling = self.armed_high && v <= l;
        self.armed_low = (self.armed_low && !rising) || v < l - h;
        self.armed_high = (self.armed_high && !falling) || v > l + h;
        match self.spec.edge {
            Edge::Rising => rising,
            Edge::Falling => falling,
            Edge::Either => rising || falling,
        }
    }

    /// Takes the next sample; returns a capture when its last post sample arrives.
    pub fn push(&mut self, s: &TelemetrySample) -> Option<Capture> {
        let fired = self.edge(s.value(self.spec.field));
        let mut done = None;
        match &mut self.phase {
            Phase::Armed if fired => {
                let mut samples = Vec::with_capacity(self.ring.len() + self.spec.post);
                samples.extend(self.ring.iter().copied());
                let trigger_index = samples.len();
                samples.push(*s);
                self.phase = Phase::Capturing(Capture { samples, trigger_index });
            }
            Phase::Capturing(c) => c.samples.push(*s),
            Phase::Armed | Phase::Stopped => {}
        }
        if let Phase::Capturing(c) = &self.phase {
            if c.samples.len() - c.trigger_index == self.spec.post {
                let next = if self.spec.rearm { Phase::Armed } else { Phase::Stopped };
                if let Phase::Capturing(c) = std::mem::replace(&mut self.phase, next) {
                    self.captures += 1;
                    done = Some(c);
                }
            }
        }
        if self.spec.pre > 0 {
            if self.ring.len() == self.spec.pre {
                self.ring.pop_front();
            }
            self.ring.push_back(*s);
        }
        done
    }
}

/// Writes a capture as CSV: a `rel` column (sample index relative to the crossing: negative
/// before, 0 at it), then the selected fields.
pub fn write_capture_to<W: Write>(out: &mut W, fields: &[usize], c: &Capture) -> io::Result<()> {
    writeln!(out, "rel,{}", select::header(fields))?;
    for (i, s) in c.samples.iter().enumerate() {
        write!(out, "{},", i as i64 - c.trigger_index as i64)?;
        write_row(out, fields, s)?;
    }
    Ok(())
}

/// [`write_capture_to`] a new file at `path`.
pub fn write_capture(path: &Path, fields: &[usize], c: &Capture) -> io::Result<()> {
    let mut f = io::BufWriter::new(std::fs::File::create(path)?);
    write_capture_to(&mut f, fields, c)?;
    f.flush()
}

/// File name of capture number `k` (1-based) of a re-armed trigger: `cap.csv` → `cap-0003.csv`.
pub fn numbered_path(path: &Path, k: u64) -> std::path::PathBuf {
    let stem = path.file_stem().map(|s| s.to_string_lossy().into_owned()).unwrap_or_default();
    let name = match path.extension() {
        Some(ext) => format!("{stem}-{k:04}.{}", ext.to_string_lossy()),
        None => format!("{stem}-{k:04}"),
    };
    path.with_file_name(name)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::telemetry::sample::field_index;
    use proptest::prelude::*;

    /// The plain crossing from `prev` to `cur` (NaN never crosses): the oracle the trigger
    /// is checked against at hysteresis 0.
    fn crosses(edge: Edge, level: f64, prev: f64, cur: f64) -> bool {
        let rising = prev < level && cur >= level;
        let falling = prev > level && cur <= level;
        match edge {
            Edge::Rising => rising,
            Edge::Falling => falling,
            Edge::Either => rising || falling,
        }
    }

    fn yd(k: u64, v: f64) -> TelemetrySample {
        TelemetrySample { cycle: k, yd_m: v, ..Default::default() }
    }

    fn spec(edge: Edge, pre: usize, post: usize, rearm: bool) -> TriggerSpec {
        TriggerSpec {
            field: field_index("yd_m").unwrap(),
            level: 0.5,
            edge,
            hysteresis: 0.0,
            pre,
            post,
            rearm,
        }
    }

    /// Feeds `values` (cycle = index) and returns the captures.
    fn run(spec: TriggerSpec, values: &[f64]) -> Vec<Capture> {
        let mut t = Trigger::new(spec);
        values.iter().enumerate().filter_map(|(k, &v)| t.push(&yd(k as u64, v))).collect()
    }

    #[test]
    fn edges() {
        let l = 0.5;
        assert!(crosses(Edge::Rising, l, 0.4, 0.6));
        assert!(crosses(Edge::Rising, l, 0.4, 0.5), "reaching the level counts");
        assert!(!crosses(Edge::Rising, l, 0.5, 0.6), "starting at the level does not");
        assert!(!crosses(Edge::Rising, l, 0.6, 0.4));
        assert!(crosses(Edge::Falling, l, 0.6, 0.4));
        assert!(crosses(Edge::Falling, l, 0.6, 0.5));
        assert!(!crosses(Edge::Falling, l, 0.4, 0.6));
        assert!(crosses(Edge::Either, l, 0.4, 0.6) && crosses(Edge::Either, l, 0.6, 0.4));
        assert!(!crosses(Edge::Either, l, 0.6, 0.7));
        for e in [Edge::Rising, Edge::Falling, Edge::Either] {
            assert!(!crosses(e, l, f64::NAN, 0.6) && !crosses(e, l, 0.4, f64::NAN));
        }
        assert_eq!("falling".parse::<Edge>(), Ok(Edge::Falling));
        assert!("up".parse::<Edge>().unwrap_err().contains("\"up\""));
    }

    #[test]
    fn a_signal_that_starts_above_the_level_does_not_fire_a_rising_trigger() {
        assert!(run(spec(Edge::Rising, 3, 2, false), &[0.9, 0.8, 0.9, 1.0]).is_empty());
        let c = run(spec(Edge::Falling, 3, 2, false), &[0.9, 0.8, 0.4, 0.3]);
        assert_eq!(c.len(), 1);
        assert_eq!((c[0].trigger_index, c[0].trigger_sample().cycle), (2, 2));
    }

    #[test]
    fn single_shot_stops_and_rearm_captures_every_crossing() {
        let square: Vec<f64> =
            (0..100).map(|k| if (k / 10) % 2 == 1 { 1.0 } else { 0.0 }).collect();
        let one = run(spec(Edge::Rising, 4, 3, false), &square);
        assert_eq!(one.len(), 1);
        assert_eq!(one[0].trigger_sample().cycle, 10);
        let all = run(spec(Edge::Rising, 4, 3, true), &square);
        let cycles: Vec<u64> = all.iter().map(|c| c.trigger_sample().cycle).collect();
        assert_eq!(cycles, [10, 30, 50, 70, 90]);
        for c in &all {
            assert_eq!((c.samples.len(), c.trigger_index), (7, 4));
        }
        let either = run(spec(Edge::Either, 0, 1, true), &square);
        assert_eq!(either.len(), 9, "rising at 10,30,..,90 and falling at 20,..,80");
    }

    #[test]
    fn hysteresis_rejects_noise_around_the_level() {
        // A clean step up through 0.5 at 5, noise of ±0.04 around the level, up to 0.9 at 45,
        // a real fall to 0.2 at 47 and a step up again at 49.
        let mut v: Vec<f64> = vec![0.0; 5];
        v.extend((0..40).map(|k| if k % 2 == 0 { 0.54 } else { 0.46 }));
        v.extend([0.9, 0.9, 0.2, 0.2, 0.9]);
        let fires = |h: f64, edge: Edge| {
            let mut sp = spec(edge, 0, 1, true);
            sp.hysteresis = h;
            run(sp, &v).iter().map(|c| c.trigger_sample().cycle).collect::<Vec<_>>()
        };
        assert_eq!(
            fires(0.0, Edge::Rising).len(),
            22,
            "without hysteresis every noisy crossing fires"
        );
        assert_eq!(fires(0.1, Edge::Rising), [5, 49], "the step, and the step after the real fall");
        assert_eq!(fires(0.1, Edge::Falling), [47], "only the real fall");
        assert_eq!(fires(0.1, Edge::Either), [5, 47, 49]);
        let mut bad = spec(Edge::Rising, 0, 1, true);
        bad.hysteresis = -0.1;
        assert!(bad.validate().unwrap_err().contains("--hysteresis"));
    }

    #[test]
    fn no_crossing_is_looked_for_while_capturing() {
        // Crossings at 5 and 7; post = 5 covers 5..=9, so the one at 7 is inside the capture.
        let v = [0.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, 1.0, 1.0, 1.0, 1.0, 1.0];
        let c = run(spec(Edge::Rising, 2, 5, true), &v);
        assert_eq!(c.len(), 1);
        assert_eq!(c[0].samples.iter().map(|s| s.cycle).collect::<Vec<_>>(), [3, 4, 5, 6, 7, 8, 9]);
    }

    #[test]
    fn capture_csv_has_rel_column_zero_at_the_crossing() {
        let ramp: Vec<f64> = (0..20).map(|k| k as f64 * 0.1).collect();
        let c = run(spec(Edge::Rising, 2, 2, false), &ramp).remove(0);
        let mut out = Vec::new();
        write_capture_to(&mut out, &[0, field_index("yd_m").unwrap()], &c).unwrap();
        assert_eq!(
            String::from_utf8(out).unwrap(),
            "rel,cycle,yd_m\n-2,3,0.30000000000000004\n-1,4,0.4\n0,5,0.5\n1,6,0.6000000000000001\n"
        );
        assert_eq!(numbered_path(Path::new("/d/cap.csv"), 3), Path::new("/d/cap-0003.csv"));
        assert_eq!(numbered_path(Path::new("cap"), 12), Path::new("cap-0012"));
    }

    proptest! {
        /// A step up at cycle `k` gives min(k, pre) samples before it and `post` from it on,
        /// consecutive, with the crossing (cycle k) at index min(k, pre).
        #[test]
        fn exactly_pre_and_post_samples_around_the_crossing(
            k in 1usize..300, pre in 0usize..120, post in 1usize..120, tail in 0usize..50,
        ) {
            let v: Vec<f64> = (0..k + post + tail).map(|i| if i < k { 0.0 } else { 1.0 }).collect();
            let c = run(spec(Edge::Rising, pre, post, false), &v);
            prop_assert_eq!(c.len(), 1);
            let c = &c[0];
            let n = pre.min(k);
            prop_assert_eq!(c.trigger_index, n);
            prop_assert_eq!(c.samples.len(), n + post);
            prop_assert_eq!(c.trigger_sample().cycle, k as u64);
            for (i, s) in c.samples.iter().enumerate() {
                prop_assert_eq!(s.cycle, (k - n + i) as u64);
            }
        }

        /// Against a brute-force search: the first capture starts at the first index whose
        /// step from its predecessor crosses the level.
        #[test]
        fn fires_at_the_first_crossing(v in proptest::collection::vec(-1.0f64..2.0, 2..200)) {
            let first = (1..v.len()).find(|&i| crosses(Edge::Either, 0.5, v[i - 1], v[i]));
            let c = run(spec(Edge::Either, 8, 1, false), &v);
            prop_assert_eq!(c.first().map(|c| c.trigger_sample().cycle as usize), first);
        }
    }
}
