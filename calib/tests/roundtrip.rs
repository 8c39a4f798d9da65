//! Synthetic round trips (issue 4, item 5): project → distort → rectify lands within 1e-6 px of
//! the ideal rectified projection; rectify then unrectify stays within 0.01 px; rows align.

use calib::{
    CameraModel, Equidistant, Pinhole, PinholeRadtan, RectifyOptions, RigidTransform, StereoRig,
};
use events::CameraId;
use nalgebra::{Matrix3, Vector3};
use proptest::prelude::*;

fn rot(wx: f64, wy: f64, wz: f64) -> Matrix3<f64> {
    calib::stereo_rectify::rotation_matrix(&Vector3::new(wx, wy, wz))
}

fn rigs() -> Vec<StereoRig> {
    let radtan = |fx: f64, c: [f64; 5]| {
        CameraModel::PinholeRadtan(PinholeRadtan {
            width: 640,
            height: 480,
            pinhole: Pinhole {
                fx,
                fy: fx * 1.001,
                cx: 322.0,
                cy: 236.5,
            },
            coeffs: c,
        })
    };
    let fish = |fx: f64| {
        CameraModel::Equidistant(Equidistant {
            width: 640,
            height: 480,
            pinhole: Pinhole {
                fx,
                fy: fx,
                cx: 318.0,
                cy: 241.0,
            },
            coeffs: [-0.01, 0.02, -0.01, 0.003],
        })
    };
    let extr = RigidTransform {
        rotation: rot(0.01, -0.02, 0.005),
        translation_m: Vector3::new(-0.12, 0.003, -0.001),
    };
    vec![
        StereoRig::from_bouguet(
            "sim radtan",
            radtan(550.0, [-0.09, 0.2, 1e-4, 2e-3, 0.0]),
            radtan(552.0, [-0.1, 0.25, 4e-4, -8e-3, 0.01]),
            extr,
            &RectifyOptions::default(),
        )
        .unwrap(),
        StereoRig::from_bouguet(
            "sim fisheye",
            fish(330.0),
            fish(331.0),
            extr,
            &RectifyOptions {
                alpha: 0.5,
                zero_disparity: false,
            },
        )
        .unwrap(),
    ]
}

#[test]
fn project_distort_rectify_matches_the_ideal_projection() {
    for rig in rigs() {
        let mut worst = 0.0f64;
        let e = *rig.cam_right_from_cam_left();
        for i in 0..2000 {
            let a = i as f64 * 0.618;
            let p_left = Vector3::new(
                0.8 * a.sin(),
                0.6 * (1.7 * a).cos(),
                1.0 + 4.0 * (0.3 * a).sin().abs(),
            );
            for (id, p_cam) in [
                (CameraId::Left, p_left),
                (CameraId::Right, e.transform_point(&p_left)),
            ] {
                let Some(raw) = rig.camera(id).project(p_cam.into()) else {
                    continue;
                };
                if !(0.0..640.0).contains(&raw[0]) || !(0.0..480.0).contains(&raw[1]) {
                    continue;
                }
                let ours = rig.rectify_point(id, raw).unwrap();
                let q =
                    rig.projection(id).fixed_view::<3, 3>(0, 0) * (rig.rect_from_cam(id) * p_cam);
                let ideal = [q.x / q.z, q.y / q.z];
                worst = worst
                    .max((ours[0] - ideal[0]).abs())
                    .max((ours[1] - ideal[1]).abs());
            }
            // Exact rigs: the same scene point lies on the same rectified row in both cameras.
            let l = rig.left().project(p_left.into()).unwrap();
            if let Some(r) = rig.right().project(e.transform_point(&p_left).into()) {
                let (rl, rr) = (
                    rig.rectify_point(CameraId::Left, l).unwrap(),
                    rig.rectify_point(CameraId::Right, r).unwrap(),
                );
                assert!(
                    (rl[1] - rr[1]).abs() < 1e-6,
                    "{}: rows {} vs {}",
                    rig.name(),
                    rl[1],
                    rr[1]
                );
            }
        }
        assert!(worst < 1e-6, "{}: {worst} px", rig.name());
    }
}

proptest! {
    #[test]
    fn rectify_then_unrectify_is_the_identity(u in 0.0f64..640.0, v in 0.0f64..480.0, right in any::<bool>(), which in 0usize..2) {
        let rig = &rigs()[which];
        let id = if right { CameraId::Right } else { CameraId::Left };
        let rect = rig.rectify_point(id, [u, v]).unwrap();
        let back = rig.unrectify_point(id, rect).unwrap();
        prop_assert!((back[0] - u).abs() < 0.01 && (back[1] - v).abs() < 0.01, "{:?} -> {:?} -> {:?}", [u, v], rect, back);
    }
}
