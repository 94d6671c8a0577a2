//! Words, bounded byte access and the control words (the first 64 words,
//! plus EXTRA more).

use super::{Control, D3plotError, Deletion, StateLayout};

/// The end mark LS-DYNA writes after the geometry and when it closes a
/// member.
pub(super) const END_MARK: f64 = -999_999.0;

/// FEMZIP writes this in place of NMMAT (control word 51).
pub(super) const FEMZIP_MARK: i64 = 76_893_465;

/// Control words every d3plot has; EXTRA (word 57) adds more.
const BASE_WORDS: usize = 64;

/// The d3plot value of the file-type word (1000 more with 64-bit user ids).
const FILE_TYPE_D3PLOT: i64 = 1;

/// Word size and byte order of a file.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(super) struct Layout {
    /// Bytes per word, 4 or 8.
    pub(super) word: usize,
    /// Whether words are little-endian.
    pub(super) little: bool,
}

impl Layout {
    /// The integer in the first word of `b` (0 where `b` is short, which
    /// callers rule out by taking `b` from [`Source::get`]).
    pub(super) fn int(self, b: &[u8]) -> i64 {
        match (self.word, self.little) {
            (4, true) => i64::from(i32::from_le_bytes(first(b))),
            (4, false) => i64::from(i32::from_be_bytes(first(b))),
            (_, true) => i64::from_le_bytes(first(b)),
            (_, false) => i64::from_be_bytes(first(b)),
        }
    }

    /// The float in the first word of `b`.
    pub(super) fn float(self, b: &[u8]) -> f64 {
        match (self.word, self.little) {
            (4, true) => f64::from(f32::from_le_bytes(first(b))),
            (4, false) => f64::from(f32::from_be_bytes(first(b))),
            (_, true) => f64::from_le_bytes(first(b)),
            (_, false) => f64::from_be_bytes(first(b)),
        }
    }

    /// Whether the first word of `b` is the end mark.
    pub(super) fn is_end_mark(self, b: &[u8]) -> bool {
        self.float(b) == END_MARK
    }

    /// Appends the floats of `b` (whole words) to `out` as triples. The
    /// layout is matched once, outside the loop, so that each loop is a
    /// plain conversion the compiler can vectorise.
    pub(super) fn push_triples(self, b: &[u8], out: &mut Vec<[f64; 3]>) {
        fn run<const W: usize>(b: &[u8], out: &mut Vec<[f64; 3]>, f: impl Fn([u8; W]) -> f64) {
            out.extend(b.chunks_exact(3 * W).map(|t| [f(first(t)), f(first(&t[W..])), f(first(&t[2 * W..]))]));
        }
        match (self.word, self.little) {
            (4, true) => run::<4>(b, out, |a| f64::from(f32::from_le_bytes(a))),
            (4, false) => run::<4>(b, out, |a| f64::from(f32::from_be_bytes(a))),
            (_, true) => run::<8>(b, out, f64::from_le_bytes),
            (_, false) => run::<8>(b, out, f64::from_be_bytes),
        }
    }

    /// Appends the floats of `b` (whole words) to `out`.
    pub(super) fn push_floats(self, b: &[u8], out: &mut Vec<f64>) {
        fn run<const W: usize>(b: &[u8], out: &mut Vec<f64>, f: impl Fn([u8; W]) -> f64) {
            out.extend(b.chunks_exact(W).map(|x| f(first(x))));
        }
        match (self.word, self.little) {
            (4, true) => run::<4>(b, out, |a| f64::from(f32::from_le_bytes(a))),
            (4, false) => run::<4>(b, out, |a| f64::from(f32::from_be_bytes(a))),
            (_, true) => run::<8>(b, out, f64::from_le_bytes),
            (_, false) => run::<8>(b, out, f64::from_be_bytes),
        }
    }

    /// Appends the integers of `b` (whole words) to `out`.
    pub(super) fn push_ints(self, b: &[u8], out: &mut Vec<i64>) {
        fn run<const W: usize>(b: &[u8], out: &mut Vec<i64>, f: impl Fn([u8; W]) -> i64) {
            out.extend(b.chunks_exact(W).map(|x| f(first(x))));
        }
        match (self.word, self.little) {
            (4, true) => run::<4>(b, out, |a| i64::from(i32::from_le_bytes(a))),
            (4, false) => run::<4>(b, out, |a| i64::from(i32::from_be_bytes(a))),
            (_, true) => run::<8>(b, out, i64::from_le_bytes),
            (_, false) => run::<8>(b, out, i64::from_be_bytes),
        }
    }
}

/// The first `N` bytes of `b`, zero-filled where `b` is shorter.
fn first<const N: usize>(b: &[u8]) -> [u8; N] {
    match b.get(..N).and_then(|s| <[u8; N]>::try_from(s).ok()) {
        Some(a) => a,
        None => {
            let mut a = [0u8; N];
            let n = b.len().min(N);
            a[..n].copy_from_slice(&b[..n]);
            a
        }
    }
}

/// The bytes of (a prefix of) one member, with the member's real length,
/// so that a read beyond the bytes tells a truncated file from a prefix.
pub(super) struct Source<'a> {
    pub(super) bytes: &'a [u8],
    pub(super) origin: &'a str,
    /// The member's real size (at least `bytes.len()`).
    pub(super) len: u64,
}

impl<'a> Source<'a> {
    /// The `n` bytes at `offset`, or a [`D3plotError::Truncated`] naming
    /// `what`: with the member's size where the member is too short, with
    /// the prefix's size where only the prefix is.
    pub(super) fn get(&self, offset: u64, n: u64, what: &str) -> Result<&'a [u8], D3plotError> {
        let end = offset.checked_add(n).ok_or_else(|| self.invalid(offset, format!("{what}: size overflows")))?;
        let have = self.bytes.len() as u64;
        if end <= have {
            // Both fit in usize: they are at most the slice's length.
            return Ok(&self.bytes[offset as usize..end as usize]);
        }
        let len = if end > self.len { self.len.max(have) } else { have };
        Err(D3plotError::Truncated {
            origin: self.origin.to_string(),
            what: what.to_string(),
            offset,
            needed: end,
            len,
        })
    }

    /// Whether `n` bytes at `offset` lie inside the member (not only the
    /// prefix).
    pub(super) fn in_member(&self, offset: u64, n: u64) -> bool {
        offset.checked_add(n).is_some_and(|end| end <= self.len.max(self.bytes.len() as u64))
    }

    pub(super) fn invalid(&self, offset: u64, what: String) -> D3plotError {
        D3plotError::Invalid { origin: self.origin.to_string(), offset, what }
    }

    pub(super) fn unsupported(&self, feature: String) -> D3plotError {
        D3plotError::Unsupported { origin: self.origin.to_string(), feature }
    }
}

/// `a * b`, or an error naming `what` when it overflows.
pub(super) fn mul(src: &Source<'_>, a: u64, b: u64, offset: u64, what: &str) -> Result<u64, D3plotError> {
    a.checked_mul(b).ok_or_else(|| src.invalid(offset, format!("{what}: size overflows")))
}

/// `a + b`, or an error naming `what` when it overflows.
pub(super) fn add(src: &Source<'_>, a: u64, b: u64, offset: u64, what: &str) -> Result<u64, D3plotError> {
    a.checked_add(b).ok_or_else(|| src.invalid(offset, format!("{what}: size overflows")))
}

/// Decimal digit `i` of `v` (0 = ones).
fn digit(v: i64, i: u32) -> i64 {
    (v / 10i64.pow(i)) % 10
}

/// Text of a run of words: NULs dropped (double-precision files may pad
/// each character word), non-ASCII bytes replaced, whitespace trimmed.
pub(super) fn text(b: &[u8]) -> String {
    let kept: Vec<u8> = b.iter().copied().filter(|&c| c != 0).collect();
    String::from_utf8_lossy(&kept).trim().to_string()
}

/// Candidate word layouts, in the order they are tried.
const LAYOUTS: [Layout; 4] = [
    Layout { word: 4, little: true },
    Layout { word: 4, little: false },
    Layout { word: 8, little: true },
    Layout { word: 8, little: false },
];

/// Whether `bytes` start like a FEMZIP-compressed d3plot (in any layout).
pub(super) fn femzip_marked(bytes: &[u8]) -> bool {
    LAYOUTS.iter().any(|&l| {
        let w = l.word;
        bytes.len() >= BASE_WORDS * w && file_type_ok(l.int(&bytes[11 * w..])) && l.int(&bytes[51 * w..]) == FEMZIP_MARK
    })
}

/// Whether a file-type word is one of LS-DYNA's binary database types, so
/// that a wrong word size or byte order is ruled out (the file may still
/// be a type this reader refuses).
fn file_type_ok(v: i64) -> bool {
    let t = if v > 1000 { v - 1000 } else { v };
    (1..=20).contains(&t)
}

/// Detects the layout: the file-type word and NDIM must be plausible.
fn detect(src: &Source<'_>) -> Result<Layout, D3plotError> {
    let bytes = src.bytes;
    for l in LAYOUTS {
        let w = l.word;
        if bytes.len() < BASE_WORDS * w {
            continue;
        }
        let word = |i: usize| l.int(&bytes[i * w..]);
        if !file_type_ok(word(11)) {
            continue;
        }
        if word(51) == FEMZIP_MARK {
            return Err(D3plotError::Femzip { origin: src.origin.to_string() });
        }
        if (2..=9).contains(&word(15)) {
            return Ok(l);
        }
    }
    // Double precision needs 512 bytes to be recognised: shorter data that
    // is no single-precision d3plot may be a cut double-precision one.
    let want = (BASE_WORDS * 8) as u64;
    if (bytes.len() as u64) < want {
        return Err(D3plotError::Truncated {
            origin: src.origin.to_string(),
            what: "control words".into(),
            offset: 0,
            needed: want,
            len: bytes.len() as u64,
        });
    }
    Err(D3plotError::NotD3plot {
        origin: src.origin.to_string(),
        reason: "no word size (4 or 8 bytes) and byte order gives a d3plot file type (word 11) and NDIM (word 15)"
            .into(),
    })
}

/// Reads and checks the control words. The state layout assumes no rigid
/// shells; [`Control::set_rigid_shells`] corrects it once the material type
/// section is read.
pub(super) fn parse_control(src: &Source<'_>) -> Result<(Control, NodeWords), D3plotError> {
    let l = detect(src)?;
    let w = l.word as u64;
    let base = src.get(0, BASE_WORDS as u64 * w, "control words")?;
    let word = |i: usize| l.int(&base[i * l.word..]);
    let extra = word(57);
    if extra < 0 {
        return Err(src.invalid(57 * w, format!("EXTRA (control word 57) is {extra}")));
    }
    let header_words = BASE_WORDS as u64 + extra as u64;
    let header = src.get(0, mul(src, header_words, w, 57 * w, "control words")?, "control words")?;
    let word = |i: usize| if (i as u64) < header_words { l.int(&header[i * l.word..]) } else { 0 };
    // Words 64.. exist only with EXTRA > 0; absent ones read 0.
    let extra_word = |i: usize| if extra > 0 { word(i) } else { 0 };

    // A count must be >= 0; its name and word index go into the message.
    let count = |i: usize, name: &str| -> Result<usize, D3plotError> {
        let v = word(i);
        usize::try_from(v).map_err(|_| src.invalid(i as u64 * w, format!("{name} (control word {i}) is {v}")))
    };
    let refuse = |i: usize, name: &str, what: &str| -> Result<(), D3plotError> {
        let v = if i >= BASE_WORDS { extra_word(i) } else { word(i) };
        if v != 0 {
            return Err(src.unsupported(format!("{what} ({name} = {v})")));
        }
        Ok(())
    };

    let file_type = word(11);
    if file_type == FILE_TYPE_D3PLOT + 1000 && l.word == 4 {
        return Err(src.unsupported("64-bit user ids in a single-precision file (file type 1001)".into()));
    }
    if file_type != FILE_TYPE_D3PLOT && file_type != FILE_TYPE_D3PLOT + 1000 {
        return Err(src.unsupported(format!("file type {file_type} (only 1, d3plot, is read)")));
    }

    let ndim = word(15);
    match ndim {
        4 | 5 => {}
        2 => return Err(src.unsupported("2D model (NDIM = 2)".into())),
        3 => return Err(src.unsupported("packed element connectivity (NDIM = 3)".into())),
        6 | 7 => return Err(src.unsupported(format!("rigid road surface data (NDIM = {ndim})"))),
        _ => return Err(src.unsupported(format!("rigid body data (NDIM = {ndim})"))),
    }

    let nodes = count(16, "NUMNP")?;
    let global_vars = count(18, "NGLBV")?;
    let flag = |i: usize, name: &str| -> Result<bool, D3plotError> {
        match word(i) {
            0 => Ok(false),
            1 => Ok(true),
            v => Err(src.unsupported(format!("{name} = {v} (0 or 1 expected)"))),
        }
    };
    let it = word(19);
    let (temp_kind, mass_scaling) = (digit(it, 0), digit(it, 1));
    if !(0..100).contains(&it) || temp_kind > 3 || mass_scaling > 1 {
        return Err(src.unsupported(format!("nodal thermal output IT = {it}")));
    }
    let has_coordinates = flag(20, "IU")?;
    let has_velocities = flag(21, "IV")?;
    let has_accelerations = flag(22, "IA")?;

    let nel8 = word(23);
    if nel8 < 0 {
        return Err(src.unsupported(format!("10-node solids with extra nodes (NEL8 = {nel8})")));
    }
    let solids = count(23, "NEL8")?;
    let solid_materials = count(24, "NUMMAT8")?;
    let solid_vars = count(27, "NV3D")?;
    let beams = count(28, "NEL2")?;
    let beam_materials = count(29, "NUMMAT2")?;
    let beam_vars = count(30, "NV1D")?;
    let shells = count(31, "NEL4")?;
    let shell_materials = count(32, "NUMMAT4")?;
    let shell_vars = count(33, "NV2D")?;
    let solid_history_vars = count(34, "NEIPH")?;
    let shell_history_vars = count(35, "NEIPS")?;
    let maxint = word(36);
    let (deletion, integration_points) = if maxint >= 0 {
        (Deletion::None, maxint)
    } else if maxint <= -10000 {
        (Deletion::Elements, -(maxint + 10000))
    } else {
        (Deletion::Nodes, -maxint)
    };
    refuse(37, "NMSPH", "SPH particles")?;
    let numbering_words = count(39, "NARBS")?;
    let thick_shells = count(40, "NELT")?;
    let thick_shell_materials = count(41, "NUMMATT")?;
    let thick_shell_vars = count(42, "NV3DT")?;
    let ioshl = [word(43), word(44), word(45), word(46)];
    refuse(47, "IALEMAT", "ALE materials")?;
    refuse(48, "NCFDV1", "CFD / multi-solver data")?;
    refuse(50, "NADAPT", "adaptive mesh parent list")?;
    let nmmat = count(51, "NMMAT")?;
    refuse(52, "NUMFLUID", "ALE fluid groups")?;
    refuse(54, "NPEFG", "airbag particles")?;
    let eight_node_shells = count(55, "NEL48")?;
    if eight_node_shells > shells {
        return Err(src.invalid(55 * w, format!("NEL48 = {eight_node_shells} exceeds NEL4 = {shells}")));
    }
    let idtdt = word(56);
    if idtdt < 0 || digit(idtdt, 0) > 1 || digit(idtdt, 1) > 1 {
        return Err(src.unsupported(format!("nodal output flags IDTDT = {idtdt}")));
    }
    refuse(64, "NEL20", "20-node solids")?;
    let solid_thermal_vars = usize::try_from(extra_word(65))
        .map_err(|_| src.invalid(65 * w, format!("NT3D (control word 65) is {}", extra_word(65))))?;
    refuse(66, "NEL27", "27-node solids")?;
    refuse(68, "NEL21P", "21-node pentahedra")?;
    refuse(69, "NEL15T", "15-node tetrahedra")?;
    refuse(71, "NEL20T", "20-node tetrahedra")?;
    refuse(72, "NEL40P", "40-node pentahedra")?;
    refuse(73, "NEL64", "64-node solids")?;
    refuse(78, "PENOUT", "nodal contact penetration output")?;
    refuse(79, "ENGOUT", "nodal contact energy density output")?;

    // Nothing in the first member sizes the parts list, so a claimed count
    // beyond one part per word of the file is refused before allocating.
    let parts = if nmmat > 0 {
        nmmat
    } else {
        solid_materials
            .checked_add(beam_materials)
            .and_then(|s| s.checked_add(shell_materials))
            .and_then(|s| s.checked_add(thick_shell_materials))
            .ok_or_else(|| src.invalid(24 * w, "material counts overflow".into()))?
    };
    if parts as u64 > src.len / w {
        return Err(src.invalid(51 * w, format!("{parts} parts (NMMAT) in a file of {} bytes", src.len)));
    }

    // Words per node of all nodal arrays, in their order in a state.
    let temperature_words = match temp_kind {
        0 => 0,
        3 => 3,
        _ => 1,
    };
    let flux_words = if temp_kind >= 2 { 3 } else { 0 };
    let node_extra = flux_words + mass_scaling as u64 + digit(idtdt, 0) as u64 + 6 * digit(idtdt, 1) as u64;

    let mut control = Control {
        word_size: l.word,
        little_endian: l.little,
        title: text(&header[..10 * l.word]),
        release: text(&header[13 * l.word..14 * l.word]),
        version: l.float(&header[14 * l.word..]),
        ndim,
        nodes,
        global_vars,
        has_temperatures: temp_kind > 0,
        has_coordinates,
        has_velocities,
        has_accelerations,
        node_words: 0,
        solids,
        solid_vars,
        solid_thermal_vars,
        thick_shells,
        thick_shell_vars,
        beams,
        beam_vars,
        shells,
        shell_vars,
        eight_node_shells,
        rigid_shells: 0,
        solid_history_vars,
        shell_history_vars,
        integration_points: integration_points as usize,
        ioshl,
        deletion,
        numbering_words,
        parts,
        header_words: header_words as usize,
        state: StateLayout {
            words: 0,
            globals: 1,
            coordinates: None,
            temperatures: None,
            velocities: None,
            accelerations: None,
            solids: 0,
            thick_shells: 0,
            beams: 0,
            shells: 0,
            deletion: None,
        },
        geometry_words: header_words,
    };
    let node_words = NodeWords { temperature: temperature_words, extra: node_extra };
    control.node_words = 3 * (u64::from(has_coordinates) + u64::from(has_velocities) + u64::from(has_accelerations))
        + temperature_words
        + node_extra;
    control.state = layout(src, &control, node_words)?;
    Ok((control, node_words))
}

/// Words per node of the nodal arrays besides coordinates, velocities
/// and accelerations, as the control words announce them.
#[derive(Debug, Clone, Copy)]
pub(super) struct NodeWords {
    /// Temperatures (1, or 3 with temperature layers; 0 without).
    pub(super) temperature: u64,
    /// Heat flux, mass scaling, dT/dt, residual forces and moments.
    pub(super) extra: u64,
}

impl Control {
    /// Records the rigid shells of the material type section (they have no
    /// shell state data) and recomputes the state layout.
    pub(super) fn set_rigid_shells(
        &mut self,
        src: &Source<'_>,
        rigid: usize,
        node_words: NodeWords,
    ) -> Result<(), D3plotError> {
        self.rigid_shells = rigid;
        self.state = layout(src, self, node_words)?;
        Ok(())
    }
}

/// The state layout of `c` (its counts and flags) with `node_words`.
fn layout(src: &Source<'_>, c: &Control, node_words: NodeWords) -> Result<StateLayout, D3plotError> {
    let what = "state size";
    let n = c.nodes as u64;
    let mut at = 1 + c.global_vars as u64;
    let mut array = |per_node: u64| -> Result<u64, D3plotError> {
        let start = at;
        at = add(src, at, mul(src, per_node, n, 0, what)?, 0, what)?;
        Ok(start)
    };
    let coordinates = if c.has_coordinates { Some(array(3)?) } else { None };
    let temperatures = if node_words.temperature > 0 { Some(array(node_words.temperature)?) } else { None };
    array(node_words.extra)?;
    let velocities = if c.has_velocities { Some(array(3)?) } else { None };
    let accelerations = if c.has_accelerations { Some(array(3)?) } else { None };
    let mut elements = |count: u64, per: u64| -> Result<u64, D3plotError> {
        let start = at;
        at = add(src, at, mul(src, count, per, 0, what)?, 0, what)?;
        Ok(start)
    };
    elements(c.solids as u64, c.solid_thermal_vars as u64)?;
    let solids = elements(c.solids as u64, c.solid_vars as u64)?;
    let thick_shells = elements(c.thick_shells as u64, c.thick_shell_vars as u64)?;
    let beams = elements(c.beams as u64, c.beam_vars as u64)?;
    let shells = elements((c.shells - c.rigid_shells.min(c.shells)) as u64, c.shell_vars as u64)?;
    let deletion = match c.deletion {
        Deletion::None => None,
        Deletion::Nodes => Some(elements(n, 1)?),
        Deletion::Elements => {
            let mut all = 0u64;
            for count in [c.solids, c.thick_shells, c.shells, c.beams] {
                all = add(src, all, count as u64, 0, what)?;
            }
            Some(elements(all, 1)?)
        }
    };
    // The state's size in bytes must be representable too.
    mul(src, at, c.word_size as u64, 0, what)?;
    Ok(StateLayout {
        words: at,
        globals: 1,
        coordinates,
        temperatures,
        velocities,
        accelerations,
        solids,
        thick_shells,
        beams,
        shells,
        deletion,
    })
}
