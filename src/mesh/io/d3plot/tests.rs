//! Hand-built tiny families: every layout (word size, byte order), states in
//! the first or in later members, cuts at every byte, refused features and
//! garbage.

use super::*;

use proptest::prelude::*;

/// Writes words in one layout.
struct Words {
    word: usize,
    little: bool,
    out: Vec<u8>,
}

impl Words {
    fn new(word: usize, little: bool) -> Self {
        Self { word, little, out: Vec::new() }
    }

    fn int(&mut self, v: i64) -> &mut Self {
        match (self.word, self.little) {
            (4, true) => self.out.extend((v as i32).to_le_bytes()),
            (4, false) => self.out.extend((v as i32).to_be_bytes()),
            (_, true) => self.out.extend(v.to_le_bytes()),
            (_, false) => self.out.extend(v.to_be_bytes()),
        }
        self
    }

    fn float(&mut self, v: f64) -> &mut Self {
        match (self.word, self.little) {
            (4, true) => self.out.extend((v as f32).to_le_bytes()),
            (4, false) => self.out.extend((v as f32).to_be_bytes()),
            (_, true) => self.out.extend(v.to_le_bytes()),
            (_, false) => self.out.extend(v.to_be_bytes()),
        }
        self
    }

    fn ints(&mut self, vs: &[i64]) -> &mut Self {
        for &v in vs {
            self.int(v);
        }
        self
    }

    /// Zero padding up to a 512-word block, as LS-DYNA closes a member.
    fn pad(&mut self) -> &mut Self {
        let block = 512 * self.word;
        let len = self.out.len().div_ceil(block) * block;
        self.out.resize(len, 0);
        self
    }
}

/// What the tiny family carries.
#[derive(Debug, Clone)]
struct Tiny {
    word: usize,
    little: bool,
    /// IU: coordinates in the states.
    coordinates: bool,
    /// MAXINT <= -10000: element deletion flags.
    deletion: bool,
    user_ids: bool,
    /// States in the first member after the geometry (else one member per
    /// `per_member` states).
    in_first: bool,
    per_member: usize,
    times: Vec<f64>,
    /// Overrides of control words (index, value).
    words: Vec<(usize, i64)>,
}

impl Tiny {
    fn new(word: usize, little: bool) -> Self {
        Self {
            word,
            little,
            coordinates: true,
            deletion: true,
            user_ids: true,
            in_first: false,
            per_member: 1,
            times: vec![0.0, 0.5],
            words: Vec::new(),
        }
    }
}

const NODES: [[f64; 3]; 5] = [[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [1.0, 1.0, 0.0], [0.0, 1.0, 0.0], [2.0, 0.5, 0.25]];
/// Shell connectivity (1-based) and material numbers; the second is a
/// triangle.
const SHELLS: [([i64; 4], i64); 2] = [([1, 2, 3, 4], 1), ([2, 5, 3, 3], 2)];
const NGLBV: usize = 2;
const NV2D: usize = 3;
const NV3D: usize = 2;
const NV1D: usize = 1;
/// User part ids in material order.
const PART_IDS: [i64; 3] = [30, 10, 20];

/// Node `n`'s coordinates in state `s`.
fn moved(n: usize, s: usize) -> [f64; 3] {
    let d = 0.25 * s as f64;
    [NODES[n][0] + d, NODES[n][1] - d, NODES[n][2] + 0.5 * d]
}

/// The tiny family.
fn build(t: &Tiny) -> Family {
    let (wsz, little) = (t.word, t.little);
    let mut h = vec![0i64; 80];
    h[11] = 1; // d3plot
    h[15] = 4;
    h[16] = NODES.len() as i64;
    h[17] = 6;
    h[18] = NGLBV as i64;
    h[20] = i64::from(t.coordinates);
    h[21] = 1; // velocities
    h[23] = 1; // one solid
    h[24] = 1;
    h[27] = NV3D as i64;
    h[28] = 1; // one beam
    h[29] = 1;
    h[30] = NV1D as i64;
    h[31] = SHELLS.len() as i64;
    h[32] = 2;
    h[33] = NV2D as i64;
    h[36] = if t.deletion { -10003 } else { 3 };
    let narbs = 16 + NODES.len() + 1 + 1 + SHELLS.len() + 3 * PART_IDS.len();
    h[39] = if t.user_ids { narbs as i64 } else { 0 };
    h[43..47].copy_from_slice(&[1000, 1000, 1000, 1000]);
    h[51] = PART_IDS.len() as i64;
    for &(i, v) in &t.words {
        h[i] = v;
    }
    let mut g = Words::new(wsz, little);
    let mut title = b"tiny test model".to_vec();
    title.resize(10 * wsz, b' ');
    g.out.extend(&title);
    g.ints(&h[10..13]);
    g.out.extend(b"R13 ");
    g.out.resize(g.out.len() + wsz - 4, b' ');
    g.float(960.0);
    g.ints(&h[15..64]);
    // EXTRA words (at most the 16 known ones are written).
    let extra = h[57].clamp(0, 16) as usize;
    g.ints(&h[64..64 + extra]);
    // Geometry: nodes, the solid, the beam, the shells.
    for n in NODES {
        g.float(n[0]).float(n[1]).float(n[2]);
    }
    g.ints(&[1, 2, 3, 4, 5, 5, 5, 5, 3]);
    g.ints(&[1, 5, 2, 0, 0, 3]);
    for (nodes, mat) in SHELLS {
        g.ints(&nodes).int(mat);
    }
    if t.user_ids {
        let p = 1000i64;
        let (n, s) = (NODES.len() as i64, SHELLS.len() as i64);
        let mu = p + n + 1 + 1 + s;
        let np = PART_IDS.len() as i64;
        g.ints(&[-p, p + n, p + n + 1, p + n + 2, p + n + 2 + s, n, 1, 1, s, 0]);
        g.ints(&[mu + np, mu, mu + 2 * np, np, 0, np]);
        g.ints(&[101, 102, 103, 104, 105, 201, 301, 401, 402]);
        g.ints(&PART_IDS).ints(&[10, 20, 30]).ints(&[2, 3, 1]);
    }
    g.float(-999_999.0);
    g.int(90001).int(3);
    for (id, name) in PART_IDS.iter().zip(["part thirty", "part ten", ""]) {
        let mut text = name.as_bytes().to_vec();
        text.resize(72, b' ');
        g.int(if t.user_ids { *id } else { 1 + PART_IDS.iter().position(|p| p == id).unwrap() as i64 });
        g.out.extend(&text);
    }
    g.int(90000);
    g.out.extend([b' '; 72]);
    g.float(-999_999.0);

    let mut members = vec![g];
    let mut states = Vec::new();
    let mut eofs = vec![None];
    for (s, &time) in t.times.iter().enumerate() {
        if !t.in_first && s % t.per_member == 0 {
            let count = members.len();
            let last = members.last_mut().unwrap();
            if count > 1 {
                *eofs.last_mut().unwrap() = Some(last.out.len() as u64);
                last.float(-999_999.0);
            }
            last.pad();
            members.push(Words::new(wsz, little));
            eofs.push(None);
        }
        let count = members.len();
        let m = members.last_mut().unwrap();
        states.push((count - 1, m.out.len() as u64));
        m.float(time);
        m.float(10.0 + s as f64).float(-1.0);
        if t.coordinates {
            for n in 0..NODES.len() {
                let c = moved(n, s);
                m.float(c[0]).float(c[1]).float(c[2]);
            }
        }
        for n in 0..NODES.len() {
            m.float(n as f64).float(0.0).float(-(s as f64));
        }
        m.float(1.0).float(2.0); // solid
        m.float(3.0); // beam
        for k in 0..SHELLS.len() * NV2D {
            m.float(k as f64);
        }
        if t.deletion {
            // Solid, shells (the triangle deleted from state 1), beam.
            m.float(1.0).float(1.0).float(if s >= 1 { 0.0 } else { 1.0 }).float(1.0);
        }
    }
    let count = members.len();
    let last = members.last_mut().unwrap();
    if t.in_first || count > 1 {
        *eofs.last_mut().unwrap() = Some(last.out.len() as u64);
        last.float(-999_999.0);
    }
    last.pad();
    Family { members: members.into_iter().map(|w| w.out).collect(), states, eofs }
}

/// A built family: its members, each state's (member, offset), and where
/// each member's closing end mark is (None: the geometry-only member).
struct Family {
    members: Vec<Vec<u8>>,
    states: Vec<(usize, u64)>,
    eofs: Vec<Option<u64>>,
}

/// `values` as a file of `word`-byte words holds them.
fn stored(values: &[f64], word: usize) -> Vec<f64> {
    values.iter().map(|&v| if word == 4 { f64::from(v as f32) } else { v }).collect()
}

fn layouts() -> [(usize, bool); 4] {
    [(4, true), (4, false), (8, true), (8, false)]
}

#[test]
fn tiny_family_reads_back_in_every_layout() {
    for (word, little) in layouts() {
        let t = Tiny::new(word, little);
        let Family { members, states: positions, .. } = build(&t);
        let m = parse_model(&members[0], "tiny").unwrap_or_else(|e| panic!("{word} {little}: {e}"));
        let c = &m.control;
        assert_eq!((c.word_size, c.little_endian), (word, little));
        assert_eq!(c.title, "tiny test model");
        assert_eq!(c.release, "R13");
        assert_eq!(c.version, 960.0);
        assert_eq!((c.nodes, c.shells, c.solids, c.beams, c.thick_shells), (5, 2, 1, 1, 0));
        assert_eq!(c.deletion, Deletion::Elements);
        assert_eq!(c.integration_points, 3);
        assert_eq!(m.coordinates, NODES.to_vec());
        assert_eq!(m.node_ids, [101, 102, 103, 104, 105]);
        assert!(m.has_user_ids && m.has_part_ids);
        let ids: Vec<i64> = m.parts.iter().map(|p| p.id).collect();
        assert_eq!(ids, PART_IDS);
        let titles: Vec<Option<&str>> = m.parts.iter().map(|p| p.title.as_deref()).collect();
        assert_eq!(titles, [Some("part thirty"), Some("part ten"), None]);
        assert_eq!(m.shells[0], Shell { id: 401, nodes: [0, 1, 2, 3], part: 0 });
        assert_eq!(m.shells[1], Shell { id: 402, nodes: [1, 4, 2, 2], part: 1 });
        assert_eq!(m.triangle_count(), 1);
        let per_state = 1 + NGLBV + 2 * 3 * NODES.len() + NV3D + NV1D + 2 * NV2D + 4;
        assert_eq!(c.state.words, per_state as u64);
        assert_eq!(c.state.coordinates, Some(1 + NGLBV as u64));
        assert_eq!(c.state.velocities, Some(1 + NGLBV as u64 + 15));
        assert_eq!(m.geometry_end, c.geometry_words * word as u64);

        let refs: Vec<&[u8]> = members.iter().map(|m| m.as_slice()).collect();
        let list = list_states(&m, &refs, "tiny").unwrap();
        let times: Vec<f64> = list.states.iter().map(|s| s.time).collect();
        assert_eq!(times, stored(&t.times, word));
        assert!(list.ended);
        assert_eq!(list.ends, [Some(MemberEnd::Padding), Some(MemberEnd::EndMark), Some(MemberEnd::EndMark)]);
        for (s, &(member, offset)) in list.states.iter().zip(&positions) {
            assert_eq!((s.member, s.offset), (member, offset));
            let coords = state_coordinates(&m, &members[member][offset as usize..], "tiny").unwrap();
            assert_eq!(coords, (0..NODES.len()).map(|n| moved(n, s.index)).collect::<Vec<_>>());
        }
    }
}

#[test]
fn states_in_the_first_member_follow_the_titles() {
    for (word, little) in layouts() {
        let mut t = Tiny::new(word, little);
        t.in_first = true;
        t.times = vec![0.0, 1.0, 2.0];
        let Family { members, states: positions, .. } = build(&t);
        assert_eq!(members.len(), 1);
        let m = parse_model(&members[0], "tiny").unwrap();
        assert_eq!(positions[0].1, m.geometry_end);
        let list = list_states(&m, &[&members[0]], "tiny").unwrap();
        assert_eq!(list.states.iter().map(|s| s.time).collect::<Vec<_>>(), stored(&t.times, word));
        assert!(list.ended);
    }
}

/// Cuts the family's concatenation at `cut` (the first member always
/// whole): members starting at or beyond it are absent.
fn cut_members(members: &[Vec<u8>], cut: usize, first_whole: bool) -> Vec<&[u8]> {
    let mut out = Vec::new();
    let mut start = 0;
    for (i, m) in members.iter().enumerate() {
        if i == 0 && first_whole {
            out.push(m.as_slice());
            continue;
        }
        if start >= cut && i > 0 {
            break;
        }
        out.push(&m[..(cut - start.min(cut)).min(m.len())]);
        start += m.len();
    }
    out
}

#[test]
fn a_cut_at_every_byte_yields_exactly_the_complete_states() {
    for (word, little) in [(4, true), (8, false)] {
        for in_first in [false, true] {
            let mut t = Tiny::new(word, little);
            t.in_first = in_first;
            t.times = vec![0.0, 0.1, 0.2, 0.3, 0.4];
            t.per_member = 2;
            let Family { members, states: positions, eofs } = build(&t);
            let m = parse_model(&members[0], "tiny").unwrap();
            let state_bytes = m.control.state_bytes() as usize;
            let first_whole = !in_first;
            let total: usize = members.iter().skip(usize::from(first_whole)).map(Vec::len).sum();
            // Where each state ends in the concatenation that is cut.
            let mut starts = vec![0usize; members.len()];
            let mut at = 0;
            for (i, b) in members.iter().enumerate().skip(usize::from(first_whole)) {
                starts[i] = at;
                at += b.len();
            }
            for cut in 0..=total {
                let parts = cut_members(&members, cut, first_whole);
                let want =
                    positions.iter().filter(|&&(mb, off)| starts[mb] + off as usize + state_bytes <= cut).count();
                if in_first && cut < m.geometry_end as usize {
                    // The geometry itself is cut: the model cannot be read,
                    // or (cut between title sections) reads with its end
                    // where the data ends.
                    match parse_model(parts[0], "tiny") {
                        Err(D3plotError::Truncated { .. }) => {}
                        Ok(short) => assert!(
                            short.geometry_end <= cut as u64 && short.coordinates == m.coordinates,
                            "cut {cut}: {} {:?}",
                            short.geometry_end,
                            short.coordinates
                        ),
                        Err(e) => panic!("cut {cut}: {e}"),
                    }
                    continue;
                }
                let list = list_states(&m, &parts, "tiny").unwrap();
                assert_eq!(list.states.len(), want, "cut at {cut} of {total} (in_first {in_first})");
                let times: Vec<f64> = list.states.iter().map(|s| s.time).collect();
                assert_eq!(times, stored(&t.times[..want], word), "cut at {cut}");
                let last = parts.len() - 1;
                let closed = eofs[last].is_some_and(|e| e as usize + word <= parts[last].len());
                assert_eq!(list.ended, closed, "cut at {cut}: ended");
            }
        }
    }
}

#[test]
fn a_scanner_fed_growing_sizes_reads_each_new_word_once() {
    let t = Tiny { per_member: 2, times: vec![0.0, 0.1, 0.2, 0.3, 0.4], ..Tiny::new(4, true) };
    let members = build(&t).members;
    let m = parse_model(&members[0], "tiny").unwrap();
    let mut scanner = StateScanner::new(&m);
    let mut read_bytes = 0usize;
    let mut found = 0;
    let total: usize = members[1..].iter().map(Vec::len).sum();
    for cut in (0..=total).step_by(7).chain([total]) {
        let parts = cut_members(&members, cut, true);
        let lens: Vec<MemberLen<'_>> =
            parts.iter().map(|p| MemberLen { origin: "tiny", len: p.len() as u64 }).collect();
        found += scanner
            .update(&lens, |i, offset, buf| {
                read_bytes += buf.len();
                buf.copy_from_slice(&parts[i][offset as usize..offset as usize + buf.len()]);
                Ok(())
            })
            .unwrap();
        assert_eq!(found, scanner.states().len());
    }
    assert_eq!(found, 5);
    assert!(scanner.ended());
    // Time words and end marks, plus the first member's zero padding once.
    assert!(read_bytes < 4096 + 200 * 4, "read {read_bytes} bytes");
    let lens = [MemberLen { origin: "tiny", len: members[0].len() as u64 }];
    assert!(matches!(scanner.update(&lens, |_, _, _| Ok(())), Err(D3plotError::FamilyChanged { .. })));
}

#[test]
fn zero_padding_is_waited_on_until_a_later_member_exists() {
    let t = Tiny::new(4, true);
    let members = build(&t).members;
    let m = parse_model(&members[0], "tiny").unwrap();
    // The first member ends in padding longer than a state.
    assert!(members[0].len() as u64 - m.geometry_end >= m.control.state_bytes());
    let alone = list_states(&m, &[&members[0]], "tiny").unwrap();
    assert_eq!((alone.states.len(), alone.ends[0], alone.ended), (0, None, false));
    let empty: &[u8] = &[];
    let with_next = list_states(&m, &[&members[0], empty], "tiny").unwrap();
    assert_eq!((with_next.states.len(), with_next.ends[0], with_next.ends[1]), (0, Some(MemberEnd::Padding), None));
}

#[test]
fn control_word_problems_are_errors() {
    let members = build(&Tiny::new(4, true)).members;
    let geometry = &members[0];
    // Too short for control words, and garbage.
    for bytes in [&[][..], &geometry[..100], &[0xffu8; 1024][..], &[0u8; 1024][..]] {
        let err = parse_model(bytes, "bad").unwrap_err();
        assert!(err.to_string().starts_with("bad: "), "{err}");
    }
    let with = |words: &[(usize, i64)]| {
        let t = Tiny { words: words.to_vec(), ..Tiny::new(4, true) };
        parse_model(&build(&t).members[0], "tiny")
    };
    let femzip = with(&[(51, 76_893_465)]).unwrap_err();
    assert!(matches!(femzip, D3plotError::Femzip { .. }), "{femzip}");
    assert!(is_femzip(&build(&Tiny { words: vec![(51, 76_893_465)], ..Tiny::new(8, false) }).members[0]));
    for (words, feature) in [
        (vec![(37, 5)], "SPH"),
        (vec![(54, 2)], "airbag"),
        (vec![(47, 1)], "ALE"),
        (vec![(15, 6)], "rigid road"),
        (vec![(15, 8)], "rigid body"),
        (vec![(15, 3)], "packed"),
        (vec![(23, -1)], "10-node"),
        (vec![(50, 4)], "adaptive"),
        (vec![(19, 7)], "IT = 7"),
        (vec![(20, 2)], "IU = 2"),
        (vec![(11, 5)], "file type 5"),
        (vec![(57, 16), (66, 0), (78, 1)], "penetration"),
    ] {
        let err = with(&words).unwrap_err();
        assert!(matches!(err, D3plotError::Unsupported { .. }), "{words:?}: {err}");
        assert!(err.to_string().contains(feature), "{words:?}: {err}");
    }
    // Absurd counts in a small file fail before any allocation.
    for (i, v) in [(16, i64::from(i32::MAX)), (31, i64::from(i32::MAX)), (39, 1 << 30), (57, 1 << 30)] {
        let err = with(&[(i, v)]).unwrap_err();
        assert!(matches!(err, D3plotError::Truncated { .. } | D3plotError::Invalid { .. }), "word {i}: {err}");
        assert!(err.to_string().contains("tiny"), "{err}");
    }
    for (i, v) in [(16, -1), (31, -5)] {
        assert!(matches!(with(&[(i, v)]), Err(D3plotError::Invalid { .. })), "word {i} = {v}");
    }
}

#[test]
fn extreme_control_words_never_panic() {
    for (word, little) in layouts() {
        let t = Tiny { per_member: 2, ..Tiny::new(word, little) };
        let family = build(&t);
        let extremes = [i64::MIN, i64::MIN + 1, -10_001, -10_000, -1, 1 << 40, i64::MAX - 1, i64::MAX];
        let extremes: Vec<i64> = if word == 4 {
            extremes.iter().map(|&v| v.clamp(i32::MIN.into(), i32::MAX.into())).collect()
        } else {
            extremes.to_vec()
        };
        for i in 10..80 {
            for &v in &extremes {
                let mut first = family.members[0].clone();
                let mut w = Words::new(word, little);
                w.int(v);
                if let Some(slot) = first.get_mut(i * word..(i + 1) * word) {
                    slot.copy_from_slice(&w.out);
                }
                if let Ok(m) = parse_model(&first, "extreme") {
                    let mut refs: Vec<&[u8]> = family.members.iter().map(Vec::as_slice).collect();
                    refs[0] = &first;
                    let _ = list_states(&m, &refs, "extreme");
                }
            }
        }
        // Extreme connectivity and id words too.
        let m = parse_model(&family.members[0], "tiny").unwrap();
        let header = m.control.header_words * word;
        for at in (header..m.geometry_end as usize).step_by(word) {
            for v in [i64::MIN, -1, 0, i64::MAX] {
                let v = if word == 4 { v.clamp(i32::MIN.into(), i32::MAX.into()) } else { v };
                let mut first = family.members[0].clone();
                let mut w = Words::new(word, little);
                w.int(v);
                first[at..at + word].copy_from_slice(&w.out);
                let _ = parse_model(&first, "extreme");
            }
        }
    }
}

#[test]
fn bad_connectivity_names_the_shell() {
    let mut members = build(&Tiny::new(4, true)).members;
    // The second shell's material number (the last word of the shells).
    let shells_end = (64 + 15 + 9 + 6 + 10) * 4;
    members[0][shells_end - 4..shells_end].copy_from_slice(&9i32.to_le_bytes());
    let err = parse_model(&members[0], "tiny").unwrap_err().to_string();
    assert!(err.contains("shell 1 (0-based) has material number 9"), "{err}");
    members[0][shells_end - 8..shells_end - 4].copy_from_slice(&0i32.to_le_bytes());
    let err = parse_model(&members[0], "tiny").unwrap_err().to_string();
    assert!(err.contains("shell 1 (0-based) has node number 0"), "{err}");
}

#[test]
fn a_prefix_asks_for_what_it_lacks() {
    let mut t = Tiny::new(8, true);
    t.in_first = true;
    let members = build(&t).members;
    let whole = parse_model(&members[0], "tiny").unwrap();
    let len = members[0].len() as u64;
    let mut have = 64;
    let model = loop {
        match parse_model_prefix(&members[0][..have], "tiny", len) {
            Err(D3plotError::Truncated { needed, .. }) => {
                assert!(needed <= len && needed > have as u64);
                have = needed as usize;
            }
            other => break other.unwrap(),
        }
    };
    assert_eq!(model, whole);
}

#[test]
fn a_model_without_user_ids_numbers_nodes_and_parts() {
    let t = Tiny { user_ids: false, deletion: false, coordinates: false, ..Tiny::new(4, false) };
    let members = build(&t).members;
    let m = parse_model(&members[0], "tiny").unwrap();
    assert!(!m.has_user_ids && !m.has_part_ids);
    assert_eq!(m.node_ids, [1, 2, 3, 4, 5]);
    assert_eq!(m.parts.iter().map(|p| p.id).collect::<Vec<_>>(), [1, 2, 3]);
    assert_eq!(m.parts[0].title.as_deref(), Some("part thirty"));
    assert_eq!(m.shells[1].id, 2);
    assert_eq!(m.control.deletion, Deletion::None);
    assert_eq!(m.control.state.coordinates, None);
    let list = list_states(&m, &members.iter().map(Vec::as_slice).collect::<Vec<_>>(), "tiny").unwrap();
    assert_eq!(list.states.len(), 2);
    let err = state_coordinates(&m, &members[1], "tiny").unwrap_err();
    assert!(matches!(err, D3plotError::NoCoordinates { .. }));
}

#[test]
fn the_file_layer_streams_a_growing_family() {
    let dir = tempfile::tempdir().unwrap();
    let t = Tiny { per_member: 2, times: vec![0.0, 0.1, 0.2, 0.3, 0.4], ..Tiny::new(4, true) };
    let members = build(&t).members;
    let path = |i: usize| dir.path().join(if i == 0 { "d3plot".to_string() } else { format!("d3plot{i:02}") });
    std::fs::write(path(0), &members[0]).unwrap();
    std::fs::write(dir.path().join("d3plot.bak"), b"not a member").unwrap();
    let mut f = D3plot::open(&path(0)).unwrap();
    assert_eq!(f.states().len(), 0);
    let mut seen = 0;
    for (i, m) in members.iter().enumerate().skip(1) {
        for cut in [1, m.len() / 3, m.len() / 2, m.len() - 1, m.len()] {
            std::fs::write(path(i), &m[..cut]).unwrap();
            seen += f.refresh().unwrap();
            assert_eq!(seen, f.states().len());
        }
    }
    assert_eq!(seen, 5);
    assert!(f.ended());
    assert_eq!(f.members().len(), 4);
    for s in 0..5 {
        let all = f.read_all_coordinates(s).unwrap();
        assert_eq!(all, (0..NODES.len()).map(|n| moved(n, s)).collect::<Vec<_>>());
        assert_eq!(f.read_coordinates(s, &[4, 0, 4]).unwrap(), [all[4], all[0], all[4]]);
        assert_eq!(f.read_shell_deletion(s).unwrap(), Some(vec![false, s >= 1]));
        assert_eq!(f.read_globals(s).unwrap(), [10.0 + s as f64, -1.0]);
    }
    let err = f.read_coordinates(0, &[5]).unwrap_err().to_string();
    assert!(err.contains("node index 5 is out of range"), "{err}");
    let err = f.read_all_coordinates(5).unwrap_err().to_string();
    assert!(err.contains("state 5 does not exist (5 complete states)"), "{err}");
    assert!(f.bytes_read() > 0);
    // The first member shrinking is a rewritten family, not fewer states.
    std::fs::write(path(0), &members[0][..100]).unwrap();
    assert!(matches!(f.refresh(), Err(D3plotError::FamilyChanged { .. })));
}

#[test]
fn a_member_over_the_limit_or_not_a_regular_file_is_refused() {
    use crate::mesh::io::IoError;
    let dir = tempfile::tempdir().unwrap();
    let t = Tiny { per_member: 2, times: vec![0.0, 0.1, 0.2], ..Tiny::new(4, true) };
    let members = build(&t).members;
    let (first, second) = (dir.path().join("d3plot"), dir.path().join("d3plot01"));
    std::fs::write(&first, &members[0]).unwrap();
    let len = members[0].len() as u64;
    let err = D3plot::open_limited(&first, len - 1).unwrap_err();
    assert!(matches!(&err, D3plotError::Member(e) if matches!(**e, IoError::TooLargeFile { .. })), "{err:?}");
    assert!(err.to_string().contains("watch.max_file_mb"), "{err}");
    // A later member larger than the limit: the family is larger in all,
    // but the member is refused.
    let mut f = D3plot::open_limited(&first, len).unwrap();
    std::fs::write(&second, [members[1].as_slice(), &vec![0; len as usize]].concat()).unwrap();
    let err = f.refresh().unwrap_err().to_string();
    assert!(err.starts_with(&second.display().to_string()) && err.contains("more than the limit"), "{err}");
    // A FIFO is refused, not waited on.
    std::fs::remove_file(&first).unwrap();
    let c = std::ffi::CString::new(first.to_str().unwrap()).unwrap();
    // SAFETY: a valid NUL-terminated path.
    assert_eq!(unsafe { libc::mkfifo(c.as_ptr(), 0o644) }, 0);
    let err = D3plot::open(&first).unwrap_err().to_string();
    assert!(err.contains("a FIFO (named pipe), not a regular file"), "{err}");
}

#[test]
fn family_members_sort_numerically() {
    let dir = tempfile::tempdir().unwrap();
    for name in
        ["d3plot100", "d3plot", "d3plot02", "d3plot10", "d3plot01", "d3plot.bak", "d3plotfoo", "d3plot1", "xd3plot"]
    {
        std::fs::write(dir.path().join(name), b"").unwrap();
    }
    std::fs::create_dir(dir.path().join("d3plot03")).unwrap();
    let names: Vec<String> = family_members(dir.path(), "d3plot")
        .unwrap()
        .iter()
        .map(|p| p.file_name().unwrap().to_string_lossy().into_owned())
        .collect();
    assert_eq!(names, ["d3plot", "d3plot01", "d3plot02", "d3plot10", "d3plot100"]);
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 500, failure_persistence: None, ..ProptestConfig::default() })]

    #[test]
    fn arbitrary_bytes_never_panic(bytes in prop::collection::vec(any::<u8>(), 0..3000)) {
        let _ = parse_model(&bytes, "fuzz");
        let _ = is_femzip(&bytes);
    }

    #[test]
    fn mutated_tiny_families_never_panic(
        layout in 0usize..4,
        edits in prop::collection::vec((any::<usize>(), any::<u8>()), 1..6),
        cut in any::<usize>(),
    ) {
        let (word, little) = layouts()[layout];
        let mut members = build(&Tiny { per_member: 2, ..Tiny::new(word, little) }).members;
        for (at, byte) in edits {
            let m = at % members.len();
            let len = members[m].len();
            // Bias towards the control words, where a flip changes sizes.
            let i = if at % 2 == 0 { at % len.min(64 * word) } else { at % len };
            members[m][i] = byte;
        }
        if let Ok(model) = parse_model(&members[0], "fuzz") {
            let refs: Vec<&[u8]> = members.iter().map(Vec::as_slice).collect();
            let _ = list_states(&model, &refs, "fuzz");
            let last = refs.len() - 1;
            let mut cut_refs = refs.clone();
            cut_refs[last] = &refs[last][..cut % (refs[last].len() + 1)];
            let _ = list_states(&model, &cut_refs, "fuzz");
            let _ = state_coordinates(&model, refs[last], "fuzz");
        }
    }
}
