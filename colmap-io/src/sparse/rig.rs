//! Rigs and frames, the two files COLMAP 3.12 added to the sparse model (`sensor/rig.h`, `scene/frame.h`).
//!
//! A rig is a set of sensors mounted together, one of them the reference; a frame is one capture of a rig
//! at one pose, listing the data (images) each sensor recorded. Models written before 3.12 have neither
//! file; COLMAP then makes one rig per camera and one frame per image, which is what `None` stands for here.

use serde::Serialize;

use crate::pose::Rigid3;

/// COLMAP's `SensorType` (`MAKE_ENUM_CLASS_OVERLOAD_STREAM(SensorType, -1, INVALID, CAMERA, IMU)`):
/// the numeric value is what binary files store, the name what text files store.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize)]
pub enum SensorType {
    /// `INVALID` (-1).
    Invalid = -1,
    /// `CAMERA` (0): the sensor id is a camera id.
    Camera = 0,
    /// `IMU` (1).
    Imu = 1,
}

impl SensorType {
    /// The value binary files store.
    pub fn id(self) -> i32 {
        self as i32
    }
    /// The type for a binary value, `None` for a value COLMAP does not define.
    pub fn from_id(id: i32) -> Option<SensorType> {
        match id {
            -1 => Some(SensorType::Invalid),
            0 => Some(SensorType::Camera),
            1 => Some(SensorType::Imu),
            _ => None,
        }
    }
    /// The name text files store (`"CAMERA"`, ...).
    pub fn name(self) -> &'static str {
        match self {
            SensorType::Invalid => "INVALID",
            SensorType::Camera => "CAMERA",
            SensorType::Imu => "IMU",
        }
    }
    /// The type for a text name (exact, upper case).
    pub fn from_name(name: &str) -> Option<SensorType> {
        match name {
            "INVALID" => Some(SensorType::Invalid),
            "CAMERA" => Some(SensorType::Camera),
            "IMU" => Some(SensorType::Imu),
            _ => None,
        }
    }
}

/// COLMAP's `sensor_t`: which sensor, by type and id (for cameras, the camera id).
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize)]
pub struct SensorId {
    /// The kind of sensor.
    pub sensor_type: SensorType,
    /// Its id within that kind.
    pub id: u32,
}

/// A non-reference sensor of a rig with its (optional, possibly not yet calibrated) pose.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct RigSensor {
    /// The sensor.
    pub sensor: SensorId,
    /// Its pose relative to the reference sensor, `None` where COLMAP has not calibrated it.
    pub sensor_from_rig: Option<Rigid3>,
}

/// One rig of `rigs.{bin,txt}`.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Rig {
    /// COLMAP's rig id.
    pub rig_id: u32,
    /// The reference sensor (whose frame is the rig frame); `None` only for a rig with no sensors.
    pub ref_sensor: Option<SensorId>,
    /// The other sensors, in file order.
    pub sensors: Vec<RigSensor>,
}

impl Rig {
    /// The sensor count the files store: the reference sensor plus the others.
    pub fn num_sensors(&self) -> usize {
        self.sensors.len() + usize::from(self.ref_sensor.is_some())
    }
}

/// COLMAP's `data_t`: one piece of data (for a camera sensor, an image id) recorded by a sensor.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize)]
pub struct DataId {
    /// The sensor that recorded it.
    pub sensor: SensorId,
    /// The data's id (an image id for camera sensors).
    pub data_id: u64,
}

/// One frame of `frames.{bin,txt}`: a rig at one pose and the data captured there.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Frame {
    /// COLMAP's frame id.
    pub frame_id: u32,
    /// The rig captured.
    pub rig_id: u32,
    /// The rig's pose.
    pub rig_from_world: Rigid3,
    /// The data recorded, in file order.
    pub data_ids: Vec<DataId>,
}
