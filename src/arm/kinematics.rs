//! Forward kinematics and the geometric Jacobian of an [`ArmModel`].

use nalgebra::allocator::Allocator;
use nalgebra::{
    DefaultAllocator, Dim, Isometry3, OMatrix, OVector, Translation3, U6, UnitQuaternion, Vector3,
};

use super::ArmModel;

impl ArmModel {
    /// `t_base_flange` at joint angles `q_rad` (one value per joint; extra values are
    /// ignored, missing ones read as 0).
    pub fn fk_flange(&self, q_rad: &[f64]) -> Isometry3<f64> {
        let mut t = Isometry3::identity();
        for (i, j) in self.joints.iter().enumerate() {
            let q = q_rad.get(i).copied().unwrap_or(0.0) + j.offset_rad;
            t = t
                * j.t_parent_joint
                * Isometry3::from_parts(
                    Translation3::identity(),
                    UnitQuaternion::from_axis_angle(&j.axis, q),
                )
                * j.t_post;
        }
        t * self.t_last_flange
    }

    /// The arm drawn as a polyline (base frame, metres): the base, each joint's origin,
    /// the flange and the TCP, at `q_rad`.
    pub fn link_points_base_m(&self, q_rad: &[f64]) -> Vec<nalgebra::Point3<f64>> {
        let mut pts = vec![nalgebra::Point3::origin()];
        let mut t = Isometry3::identity();
        for (i, j) in self.joints.iter().enumerate() {
            let q = q_rad.get(i).copied().unwrap_or(0.0) + j.offset_rad;
            t *= j.t_parent_joint;
            pts.push(nalgebra::Point3::from(t.translation.vector));
            t =
                t * Isometry3::from_parts(
                    Translation3::identity(),
                    UnitQuaternion::from_axis_angle(&j.axis, q),
                ) * j.t_post;
        }
        let flange = t * self.t_last_flange;
        pts.push(nalgebra::Point3::from(flange.translation.vector));
        let tcp = flange * self.gripper.t_flange_tcp;
        pts.push(nalgebra::Point3::from(tcp.translation.vector));
        pts
    }

    /// `t_base_tcp` at `q_rad`: the gripper's grasp point, z = approach, x = closing axis.
    pub fn fk_tcp(&self, q_rad: &[f64]) -> Isometry3<f64> {
        self.fk_flange(q_rad) * self.gripper.t_flange_tcp
    }

    /// `t_base_tcp` and the 6 x n geometric Jacobian at the TCP, base frame: rows
    /// 0-2 linear velocity (m/rad), rows 3-5 angular velocity. `n` is [`ArmModel::dof`]
    /// as a nalgebra dimension (`Const<6>` keeps the IK's matrices on the stack).
    pub fn tcp_jacobian<D: Dim>(
        &self,
        q_rad: &OVector<f64, D>,
        n: D,
    ) -> (Isometry3<f64>, OMatrix<f64, U6, D>)
    where
        DefaultAllocator: Allocator<U6, D> + Allocator<D>,
    {
        // Rows 0-2 hold each joint's origin until the TCP is known, rows 3-5 its axis.
        let mut jac = OMatrix::<f64, U6, D>::zeros_generic(U6, n);
        let mut t = Isometry3::identity();
        for (i, j) in self.joints.iter().enumerate() {
            let q = q_rad[i] + j.offset_rad;
            t *= j.t_parent_joint;
            let w = t.rotation * j.axis.into_inner();
            jac.fixed_view_mut::<3, 1>(0, i)
                .copy_from(&t.translation.vector);
            jac.fixed_view_mut::<3, 1>(3, i).copy_from(&w);
            t =
                t * Isometry3::from_parts(
                    Translation3::identity(),
                    UnitQuaternion::from_axis_angle(&j.axis, q),
                ) * j.t_post;
        }
        let tcp = t * self.t_last_flange * self.gripper.t_flange_tcp;
        let p = tcp.translation.vector;
        for i in 0..self.joints.len() {
            let o: Vector3<f64> = jac.fixed_view::<3, 1>(0, i).into_owned();
            let w: Vector3<f64> = jac.fixed_view::<3, 1>(3, i).into_owned();
            jac.fixed_view_mut::<3, 1>(0, i)
                .copy_from(&w.cross(&(p - o)));
        }
        (tcp, jac)
    }
}

/// Position and orientation error from `t_current` to `t_target` (base frame): the
/// translation difference (m) and the rotation vector of `R_target * R_current^T` (rad).
pub fn pose_error(
    t_target: &Isometry3<f64>,
    t_current: &Isometry3<f64>,
) -> (Vector3<f64>, Vector3<f64>) {
    let dp = t_target.translation.vector - t_current.translation.vector;
    let dr = (t_target.rotation * t_current.rotation.inverse()).scaled_axis();
    (dp, dr)
}
