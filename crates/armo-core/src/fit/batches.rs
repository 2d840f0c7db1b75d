//! Contiguous pose batches with overlaps, and joining their solutions without seams.
//!
//! Batch b owns the frames `core_start..core_end` and is fitted on
//! `core_start − overlap .. core_end + overlap` (clipped to the session). A frame fitted by two
//! batches takes their cross-fade: each batch's weight is 1 inside its core and ramps linearly
//! to 0 across the `2 · overlap` frames around its boundary, and the weights are normalised.

use crate::error::{ArmoError, Result};
use crate::params::Params;
use nalgebra::Vector3;

/// The contiguous batches `(core_start, core_end, extended_start, extended_end)`.
pub fn batches(n_frames: usize, batch_size: usize, overlap: usize) -> Vec<(usize, usize, usize, usize)> {
    (0..n_frames)
        .step_by(batch_size)
        .map(|s| {
            let e = (s + batch_size).min(n_frames);
            (s, e, s.saturating_sub(overlap), (e + overlap).min(n_frames))
        })
        .collect()
}

/// Joins the batches' solutions: each frame from the batch that owns it, cross-faded linearly
/// with the neighbour over the frames both fitted.
pub(super) fn join_batches(ranges: &[(usize, usize, usize, usize)], fitted: &[Params], shape: &Params) -> Result<Params> {
    let t_frames = ranges.last().map_or(0, |r| r.1);
    let fitted: Vec<Option<&Params>> = fitted.iter().map(Some).collect();
    join_frames(ranges, &fitted, 0, t_frames, &shape.bone_scales, shape.scale)
}

/// The joined parameters of frames `start..end` (see the module docs), from the batches whose
/// extended ranges hold them; `fitted[b]` is batch b's solution over its extended range, or
/// `None` where it is not needed (or not known yet: then asking for its frames is an error).
pub fn join_frames(
    ranges: &[(usize, usize, usize, usize)],
    fitted: &[Option<&Params>],
    start: usize,
    end: usize,
    bone_scales: &[f64],
    scale: f64,
) -> Result<Params> {
    if fitted.len() != ranges.len() {
        return Err(ArmoError::Shape(format!("{} batch solutions for {} batches", fitted.len(), ranges.len())));
    }
    let t_frames = ranges.last().map_or(0, |r| r.1);
    if start > end || end > t_frames {
        return Err(ArmoError::Shape(format!("frames {start}..{end} outside the {t_frames} frames of the batches")));
    }
    let n_joints = bone_scales.len();
    let mut out = Params {
        bone_scales: bone_scales.to_vec(),
        rotvecs: Vec::with_capacity(end - start),
        translations: Vec::with_capacity(end - start),
        scale,
        keypoint_offsets: Vec::new(),
    };
    for t in start..end {
        // Batches whose extended range holds t, with their blend weights.
        let mut rot = vec![Vector3::zeros(); n_joints];
        let mut trans = Vector3::zeros();
        let mut total = 0.0;
        for (b, &(core_start, core_end, ext_start, ext_end)) in ranges.iter().enumerate() {
            if t < ext_start || t >= ext_end {
                continue;
            }
            let Some(batch) = fitted[b] else {
                return Err(ArmoError::Value(format!("frame {t} needs pose batch {b}, which is not given")));
            };
            if batch.n_frames() != ext_end - ext_start || batch.rotvecs.first().is_some_and(|r| r.len() != n_joints) {
                return Err(ArmoError::Shape(format!(
                    "pose batch {b} has {} frames; its range {ext_start}..{ext_end} needs {} with {n_joints} joints",
                    batch.n_frames(),
                    ext_end - ext_start
                )));
            }
            // Weight 1 inside the core, ramping to 0 across the overlap on either side.
            // Without overlap (width 0) the ramp is a step at the core's edge.
            let ramp = |d: f64, width: f64| {
                if width <= 0.0 {
                    if d >= 0.0 { 1.0 } else { 0.0 }
                } else {
                    (0.5 + d / width).clamp(0.0, 1.0)
                }
            };
            let width = 2.0 * (core_start - ext_start).max(ext_end - core_end) as f64;
            let tf = t as f64 + 0.5;
            let w = if t < core_start {
                ramp(tf - core_start as f64, width)
            } else if t >= core_end {
                ramp(core_end as f64 - tf, width)
            } else {
                let left = if b > 0 { ramp(tf - core_start as f64, width) } else { 1.0 };
                let right = if b + 1 < ranges.len() { ramp(core_end as f64 - tf, width) } else { 1.0 };
                left.min(right)
            };
            if w <= 0.0 {
                continue;
            }
            let local = t - ext_start;
            for (r, x) in rot.iter_mut().zip(&batch.rotvecs[local]) {
                *r += x * w;
            }
            trans += batch.translations[local] * w;
            total += w;
        }
        out.rotvecs.push(rot.iter().map(|r| r / total).collect());
        out.translations.push(trans / total);
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn batches_cover_every_frame_once_in_their_cores() {
        let b = batches(650, 300, 10);
        assert_eq!(b, vec![(0, 300, 0, 310), (300, 600, 290, 610), (600, 650, 590, 650)]);
    }

    #[test]
    fn batches_without_overlap_join_as_a_plain_concatenation() {
        let ranges = batches(40, 20, 0);
        let mk = |v: f64| Params {
            bone_scales: vec![1.0],
            rotvecs: vec![vec![Vector3::new(v, 0.0, 0.0)]; 20],
            translations: vec![Vector3::new(v, 0.0, 0.0); 20],
            scale: 1.0,
            keypoint_offsets: Vec::new(),
        };
        let joined = join_batches(&ranges, &[mk(0.0), mk(1.0)], &mk(0.0)).expect("both batches given");
        let xs: Vec<f64> = joined.translations.iter().map(|t| t.x).collect();
        assert!(xs[..20].iter().all(|&x| x == 0.0) && xs[20..].iter().all(|&x| x == 1.0), "{xs:?}");
    }

    #[test]
    fn cross_fade_weights_sum_to_one_and_blend_linearly() {
        let ranges = batches(40, 20, 4);
        let mk = |v: f64, n: usize| Params {
            bone_scales: vec![1.0],
            rotvecs: vec![vec![Vector3::new(v, 0.0, 0.0)]; n],
            translations: vec![Vector3::new(v, 0.0, 0.0); n],
            scale: 1.0,
            keypoint_offsets: Vec::new(),
        };
        let fitted = vec![mk(0.0, 24), mk(1.0, 24)];
        let joined = join_batches(&ranges, &fitted, &mk(0.0, 0)).expect("both batches given");
        let xs: Vec<f64> = joined.translations.iter().map(|t| t.x).collect();
        assert!(xs[..16].iter().all(|&x| x == 0.0) && xs[24..].iter().all(|&x| x == 1.0), "{xs:?}");
        assert!(xs[16..24].windows(2).all(|w| w[1] > w[0]), "{xs:?}");
        assert!((xs[19] + xs[20] - 1.0).abs() < 1e-12);
    }

    #[test]
    fn joining_a_range_equals_the_same_frames_of_the_whole_join() {
        let ranges = batches(70, 20, 5);
        let fitted: Vec<Params> = ranges
            .iter()
            .map(|&(_, _, s, e)| Params {
                bone_scales: vec![1.0],
                rotvecs: (s..e).map(|t| vec![Vector3::new(t as f64 * 0.01 + s as f64, 0.0, 0.0)]).collect(),
                translations: (s..e).map(|t| Vector3::new(t as f64, s as f64, 0.0)).collect(),
                scale: 1.0,
                keypoint_offsets: Vec::new(),
            })
            .collect();
        let whole = join_batches(&ranges, &fitted, &fitted[0]).expect("every batch given");
        // Frames 22..38 lie in batch 1's core; batch 3 is not needed and not given.
        let some: Vec<Option<&Params>> = fitted.iter().enumerate().map(|(b, p)| (b < 3).then_some(p)).collect();
        let part = join_frames(&ranges, &some, 22, 38, &[1.0], 1.0).expect("batches 0-2 cover frames 22..38");
        assert_eq!(part.rotvecs[..], whole.rotvecs[22..38]);
        assert_eq!(part.translations[..], whole.translations[22..38]);
        assert!(join_frames(&ranges, &some, 50, 60, &[1.0], 1.0).is_err(), "batch 3 is missing");
    }
}
