//! One solver component prepared for encoding: its semi-regular structure,
//! how a timestep of the solver mesh becomes positions of that structure
//! (the transfer map of a remeshing, or nothing when the files already are
//! semi-regular), and the frame the network sees them in.

use crate::mesh::TriMesh;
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

impl Component {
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
}
