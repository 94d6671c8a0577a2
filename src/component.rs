//! One solver component prepared for encoding: its semi-regular structure,
//! how a timestep of the solver mesh becomes positions of that structure
//! (the transfer map of a remeshing, or nothing when the files already are
//! semi-regular), and the frame the network sees them in.
//!
//! This is the component pipeline both the daemon and `cosma analyze` run:
//! a reference step becomes a [`Component`] through [`Component::prepare`],
//! and a [`ComponentEncoder`] turns its later steps into per-patch latents
//! in batches. What is around it differs: the daemon parks steps while a
//! component is remeshed, maps variants and stores every batch; `analyze`
//! reads whole runs at once and keeps the latents in memory.

use crate::mesh::TriMesh;
use crate::model::codec::{CodecError, Encoding, MeshCodec};
use crate::model::Cosma;
use crate::semireg::{
    ingest, remesh, RemeshError, RemeshOptions, Remeshed, SemiRegError, SemiRegular, TransferError, TransferMap,
};

/// Why a component cannot be prepared or a timestep mapped.
#[derive(Debug, thiserror::Error)]
#[allow(missing_docs)] // variant fields are named in the messages
pub enum ComponentError {
    /// Remeshing the reference failed.
    #[error(transparent)]
    Remesh(#[from] RemeshError),
    /// The semi-regular input does not fit its base mesh.
    #[error(transparent)]
    SemiReg(#[from] SemiRegError),
    /// A timestep does not fit the reference's transfer map.
    #[error(transparent)]
    Transfer(#[from] TransferError),
    /// A semi-regular timestep with other connectivity than the reference.
    #[error("{what} differs from the reference mesh ({got} vs {expected})")]
    Connectivity { what: &'static str, got: usize, expected: usize },
    /// A coordinate is NaN or infinite.
    #[error("vertex {vertex} has a non-finite coordinate")]
    NonFinite { vertex: usize },
}

/// The similarity transform into the network's frame: `x' = (x - centre) * scale`.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Frame {
    /// Subtracted first.
    pub centre: [f64; 3],
    /// Then multiplied.
    pub scale: f64,
}

impl Frame {
    /// No change: data already in the model's frame (such as GALLOP's
    /// published timesteps, normalised to [-1, 1]).
    pub const IDENTITY: Frame = Frame { centre: [0.0; 3], scale: 1.0 };

    /// Centres the bounding box of `mesh` and scales its longest side to
    /// [-1, 1]. One scale for all axes: per-axis scaling would distort a
    /// long thin part (a rail 10x longer than wide) beyond recognition.
    pub fn unit_box(mesh: &TriMesh) -> Frame {
        let Some((lo, hi)) = mesh.bounding_box() else { return Self::IDENTITY };
        let half = (0..3).map(|k| (hi[k] - lo[k]) / 2.0).fold(0.0, f64::max);
        if !half.is_finite() || half <= 0.0 {
            return Self::IDENTITY;
        }
        Frame { centre: std::array::from_fn(|k| (lo[k] + hi[k]) / 2.0), scale: 1.0 / half }
    }

    /// Applies the frame.
    pub fn apply(&self, p: [f64; 3]) -> [f64; 3] {
        std::array::from_fn(|k| (p[k] - self.centre[k]) * self.scale)
    }

    /// Undoes the frame.
    pub fn invert(&self, p: [f64; 3]) -> [f64; 3] {
        std::array::from_fn(|k| p[k] / self.scale + self.centre[k])
    }
}

/// A component ready to encode timesteps.
#[derive(Debug, Clone)]
pub struct Component {
    /// The patch structure every timestep is encoded on.
    pub semireg: SemiRegular,
    /// The semi-regular mesh of the reference timestep (original frame).
    pub rest: TriMesh,
    /// The base mesh (original frame).
    pub base: TriMesh,
    /// Solver mesh → semi-regular positions; None if the files already are
    /// the semi-regular mesh.
    pub map: Option<TransferMap>,
    /// Into the network's frame.
    pub frame: Frame,
}

/// How a component's structure is made from its reference step.
#[derive(Debug, Clone, Copy)]
pub enum Preparation<'a> {
    /// Solver meshes: the reference is remeshed (see [`Component::remesh`]).
    Remesh(&'a RemeshOptions),
    /// The steps already are semi-regular over `base` (see
    /// [`Component::semi_regular`]).
    SemiRegular {
        /// The base mesh the reference was subdivided from.
        base: &'a TriMesh,
        /// The refinement level, if known (else found from the counts).
        level: Option<u32>,
        /// Into the network's frame.
        frame: Frame,
    },
}

impl Component {
    /// The component of `reference`, as `how` says; with the remeshing's
    /// quality report when it was remeshed.
    pub fn prepare(reference: &TriMesh, how: Preparation) -> Result<(Self, Option<Remeshed>), ComponentError> {
        match how {
            Preparation::Remesh(opts) => Self::remesh(reference, opts).map(|(c, r)| (c, Some(r))),
            Preparation::SemiRegular { base, level, frame } => {
                Self::semi_regular(reference, base, level, frame).map(|c| (c, None))
            }
        }
    }

    /// Remeshes the reference timestep once (its frame: [`Frame::unit_box`]).
    pub fn remesh(reference: &TriMesh, opts: &RemeshOptions) -> Result<(Self, Remeshed), ComponentError> {
        let r = remesh(reference, opts)?;
        let c = Component {
            semireg: r.semireg.clone(),
            rest: r.mesh.clone(),
            base: r.base.clone(),
            map: Some(r.map.clone()),
            frame: Frame::unit_box(reference),
        };
        Ok((c, r))
    }

    /// Takes semi-regular timesteps over `base` as they are.
    pub fn semi_regular(
        reference: &TriMesh,
        base: &TriMesh,
        level: Option<u32>,
        frame: Frame,
    ) -> Result<Self, ComponentError> {
        let semireg = ingest(reference, base, level)?;
        Ok(Component { semireg, rest: reference.clone(), base: base.clone(), map: None, frame })
    }

    /// Semi-regular vertex count.
    pub fn num_vertices(&self) -> usize {
        self.rest.positions.len()
    }

    /// Positions of one timestep on the semi-regular structure, in the
    /// original frame.
    pub fn semireg_positions(&self, step: &TriMesh, out: &mut Vec<[f64; 3]>) -> Result<(), ComponentError> {
        if let Some(v) = step.positions.iter().position(|p| p.iter().any(|c| !c.is_finite())) {
            return Err(ComponentError::NonFinite { vertex: v });
        }
        match &self.map {
            Some(map) => {
                map.check(step)?;
                map.apply_positions(&step.positions, out)?;
            }
            None => {
                if step.positions.len() != self.rest.positions.len() {
                    return Err(ComponentError::Connectivity {
                        what: "vertex count",
                        got: step.positions.len(),
                        expected: self.rest.positions.len(),
                    });
                }
                if step.faces != self.rest.faces {
                    let got =
                        step.faces.iter().zip(&self.rest.faces).position(|(a, b)| a != b).unwrap_or(step.faces.len());
                    return Err(ComponentError::Connectivity {
                        what: "face list (first difference at face index)",
                        got,
                        expected: self.rest.faces.len(),
                    });
                }
                out.clear();
                out.extend_from_slice(&step.positions);
            }
        }
        Ok(())
    }

    /// Positions of one timestep as the network reads them: semi-regular,
    /// in the network frame, `vertices x 3` as f32.
    pub fn network_positions(
        &self,
        step: &TriMesh,
        scratch: &mut Vec<[f64; 3]>,
        out: &mut Vec<f32>,
    ) -> Result<(), ComponentError> {
        self.semireg_positions(step, scratch)?;
        out.clear();
        out.extend(scratch.iter().flat_map(|&p| self.frame.apply(p)).map(|v| v as f32));
        Ok(())
    }

    /// Positions of a timestep of another connectivity than the reference
    /// (a variant) as the network reads them: through `map` onto the
    /// template, then into the frame.
    pub fn variant_positions(
        &self,
        map: &TransferMap,
        step: &TriMesh,
        scratch: &mut Vec<[f64; 3]>,
        out: &mut Vec<f32>,
    ) -> Result<(), ComponentError> {
        if let Some(v) = step.positions.iter().position(|p| p.iter().any(|c| !c.is_finite())) {
            return Err(ComponentError::NonFinite { vertex: v });
        }
        map.apply_positions(&step.positions, scratch)?;
        out.clear();
        out.extend(scratch.iter().flat_map(|&p| self.frame.apply(p)).map(|v| v as f32));
        Ok(())
    }

    /// Centroid of every patch (mean of its grid vertices) on the rest mesh.
    pub fn patch_centroids(&self) -> Vec<[f64; 3]> {
        (0..self.semireg.num_patches())
            .map(|f| {
                let g = self.semireg.grid(f);
                let n = g.len() as f64;
                g.iter().fold([0.0; 3], |a, &v| {
                    let p = self.rest.positions[v as usize];
                    [a[0] + p[0] / n, a[1] + p[1] / n, a[2] + p[2] / n]
                })
            })
            .collect()
    }

    /// The patch (base face) of every face of the semi-regular mesh, in the
    /// order of `self.semireg.faces()`.
    pub fn face_patches(&self) -> Vec<usize> {
        let per = 4usize.pow(self.semireg.level());
        (0..self.semireg.num_patches()).flat_map(|f| std::iter::repeat_n(f, per)).collect()
    }
}

/// A component with its codec and the batch of steps waiting to be
/// encoded: steps go in as meshes (or positions already mapped) with a tag
/// of the caller's (the daemon's watcher event, `analyze`'s step number),
/// and come out as latents, one batch through the network at a time.
pub struct ComponentEncoder<'m, T> {
    component: Component,
    codec: MeshCodec<'m>,
    pending: Vec<(T, Vec<f32>)>,
    scratch: Vec<[f64; 3]>,
}

/// A batch through the network: the tags in the order they were pushed,
/// and their encodings in the same order, or why the batch failed (every
/// step of it).
pub struct EncodedBatch<T> {
    /// The pushed tags, oldest first.
    pub tags: Vec<T>,
    /// One encoding a tag.
    pub encoded: Result<Vec<Encoding>, CodecError>,
}

impl<'m, T> ComponentEncoder<'m, T> {
    /// Builds the codec of `component` for `model` (its tables once).
    pub fn new(model: &'m Cosma, component: Component) -> Result<Self, CodecError> {
        let codec = MeshCodec::new(model, &component.semireg)?;
        Ok(Self { component, codec, pending: Vec::new(), scratch: Vec::new() })
    }

    /// The component steps are encoded on.
    pub fn component(&self) -> &Component {
        &self.component
    }

    /// Number of patches (latents per step).
    pub fn num_patches(&self) -> usize {
        self.codec.num_patches()
    }

    /// Steps waiting for [`ComponentEncoder::encode_pending`].
    pub fn pending(&self) -> usize {
        self.pending.len()
    }

    /// Queues a step of the reference's connectivity; the number now
    /// waiting. A step that does not fit is refused and not queued.
    pub fn push(&mut self, tag: T, step: &TriMesh) -> Result<usize, ComponentError> {
        let mut positions = Vec::new();
        self.component.network_positions(step, &mut self.scratch, &mut positions)?;
        Ok(self.push_positions(tag, positions))
    }

    /// Queues a step of a variant, mapped by `map` (see
    /// [`Component::variant_positions`]); the number now waiting.
    pub fn push_variant(&mut self, tag: T, map: &TransferMap, step: &TriMesh) -> Result<usize, ComponentError> {
        let mut positions = Vec::new();
        self.component.variant_positions(map, step, &mut self.scratch, &mut positions)?;
        Ok(self.push_positions(tag, positions))
    }

    /// Queues positions already in the network's frame (from
    /// [`Component::network_positions`], for callers that map steps on
    /// several threads); the number now waiting.
    pub fn push_positions(&mut self, tag: T, positions: Vec<f32>) -> usize {
        self.pending.push((tag, positions));
        self.pending.len()
    }

    /// Encodes every waiting step in one pass through the network and
    /// empties the queue.
    pub fn encode_pending(&mut self) -> EncodedBatch<T> {
        let pending = std::mem::take(&mut self.pending);
        let views: Vec<&[f32]> = pending.iter().map(|(_, p)| p.as_slice()).collect();
        let encoded = self.codec.encode_batch(&views);
        EncodedBatch { tags: pending.into_iter().map(|(t, _)| t).collect(), encoded }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::mesh::shapes;

    #[test]
    fn unit_box_frame_by_hand() {
        let m = TriMesh { positions: vec![[0.0, 0.0, 0.0], [4.0, 1.0, 2.0], [2.0, 0.0, 0.0]], faces: vec![[0, 1, 2]] };
        let f = Frame::unit_box(&m);
        assert_eq!(f.centre, [2.0, 0.5, 1.0]);
        assert_eq!(f.scale, 0.5);
        assert_eq!(f.apply([4.0, 1.0, 2.0]), [1.0, 0.25, 0.5]);
        assert_eq!(f.invert(f.apply([3.0, -1.0, 7.0])), [3.0, -1.0, 7.0]);
        let flat = TriMesh { positions: vec![[1.0; 3]; 3], faces: vec![[0, 1, 2]] };
        assert_eq!(Frame::unit_box(&flat), Frame::IDENTITY);
    }

    #[test]
    fn semi_regular_component_checks_connectivity() {
        let base = shapes::icosahedron();
        let (_, sr_mesh) = crate::semireg::subdivide(&base, 1).unwrap();
        let c = Component::semi_regular(&sr_mesh, &base, Some(1), Frame::IDENTITY).unwrap();
        assert_eq!(c.patch_centroids().len(), 20);
        assert_eq!(c.face_patches().len(), sr_mesh.faces.len());
        let (mut s, mut out) = (Vec::new(), Vec::new());
        c.network_positions(&sr_mesh, &mut s, &mut out).unwrap();
        assert_eq!(out.len(), 3 * sr_mesh.positions.len());
        let mut other = sr_mesh.clone();
        other.faces.swap(0, 1);
        assert!(c.semireg_positions(&other, &mut s).unwrap_err().to_string().contains("face list"));
        other = sr_mesh.clone();
        other.positions.pop();
        assert!(c.semireg_positions(&other, &mut s).is_err());
        other = sr_mesh.clone();
        other.positions[3][1] = f64::NAN;
        assert!(matches!(c.semireg_positions(&other, &mut s), Err(ComponentError::NonFinite { vertex: 3 })));
    }

    #[test]
    fn the_encoder_batches_steps_in_push_order_and_refuses_misfits() {
        use crate::model::{ModelConfig, Params};
        let base = shapes::icosahedron();
        let (_, mesh) = crate::semireg::subdivide(&base, 2).unwrap();
        let vm = candle_nn::VarMap::new();
        let arch = ModelConfig { level: 2, k: 3, channels: [4, 8], latent: 5, in_channels: 3 };
        let model = Cosma::new(arch, &mut Params::new(&vm, 4, &candle_core::Device::Cpu), 1).unwrap();
        let how = Preparation::SemiRegular { base: &base, level: Some(2), frame: Frame::IDENTITY };
        let (c, report) = Component::prepare(&mesh, how).unwrap();
        assert!(report.is_none());
        let mut enc = ComponentEncoder::new(&model, c).unwrap();
        assert_eq!(enc.num_patches(), 20);
        let mut moved = mesh.clone();
        moved.positions.iter_mut().for_each(|p| p[0] *= 2.0);
        assert_eq!(enc.push("rest", &mesh).unwrap(), 1);
        let mut short = mesh.clone();
        short.positions.pop();
        assert!(enc.push("short", &short).is_err());
        assert_eq!(enc.push("moved", &moved).unwrap(), 2);
        let batch = enc.encode_pending();
        assert_eq!((batch.tags.as_slice(), enc.pending()), (&["rest", "moved"][..], 0));
        let got = batch.encoded.unwrap();
        // Each encoding is the codec's for that step alone.
        let mut codec = MeshCodec::new(&model, &enc.component().semireg).unwrap();
        for (step, e) in [&mesh, &moved].iter().zip(&got) {
            let pos: Vec<f32> = step.positions.iter().flat_map(|p| p.map(|x| x as f32)).collect();
            let alone = codec.encode(&pos).unwrap();
            assert_eq!(alone.means, e.means);
            assert!(alone.latents.iter().zip(&e.latents).all(|(a, b)| (a - b).abs() < 1e-5));
        }
        assert!(enc.encode_pending().encoded.unwrap().is_empty());
    }
}
