//! Channel layout of one motion frame, `M = [O_w, O_xz, O_y, P, V, R, L]` (paper §3.1):
//!
//! | channels        | what                                                        | unit            |
//! |-----------------|-------------------------------------------------------------|-----------------|
//! | 0               | root angular velocity about y (heading change since the previous frame) | rad / frame |
//! | 1, 2            | root x, z displacement since the previous frame, in the current heading frame | m / frame |
//! | 3               | root height                                                 | m               |
//! | 4 .. 4+3J       | joint positions in root space (heading frame, origin under the root) | m      |
//! | .. +3J          | joint velocities in root space                              | m / frame       |
//! | .. +6J          | 6D local joint rotations (root: relative to the heading)    | unitless        |
//! | .. +C           | foot contact labels (left heel, left toe, right heel, right toe) | 0 or 1     |
//!
//! Frames are at the model rate (30 fps), so "per frame" is 1/30 s.

/// What a channel holds; used to pick normalisation rules and to decode.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ChannelKind {
    RootAngularVelocity,
    RootDisplacement,
    RootHeight,
    Position,
    Velocity,
    Rotation6d,
    Contact,
}

/// Number of root channels (angular velocity, x/z displacement, height).
pub const ROOT_CHANNELS: usize = 4;

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct FeatureLayout {
    pub joints: usize,
    pub contacts: usize,
}

impl FeatureLayout {
    pub const fn new(joints: usize, contacts: usize) -> Self {
        FeatureLayout { joints, contacts }
    }

    /// Total channels: `4 + J * (3 + 3 + 6) + C`.
    pub const fn channels(&self) -> usize {
        ROOT_CHANNELS + self.joints * 12 + self.contacts
    }

    pub const fn positions(&self) -> usize {
        ROOT_CHANNELS
    }

    pub const fn velocities(&self) -> usize {
        ROOT_CHANNELS + 3 * self.joints
    }

    pub const fn rotations(&self) -> usize {
        ROOT_CHANNELS + 6 * self.joints
    }

    pub const fn contact_labels(&self) -> usize {
        ROOT_CHANNELS + 12 * self.joints
    }

    /// The kind of channel `c`, or `None` past the end.
    pub const fn kind(&self, c: usize) -> Option<ChannelKind> {
        if c == 0 {
            Some(ChannelKind::RootAngularVelocity)
        } else if c < 3 {
            Some(ChannelKind::RootDisplacement)
        } else if c < ROOT_CHANNELS {
            Some(ChannelKind::RootHeight)
        } else if c < self.velocities() {
            Some(ChannelKind::Position)
        } else if c < self.rotations() {
            Some(ChannelKind::Velocity)
        } else if c < self.contact_labels() {
            Some(ChannelKind::Rotation6d)
        } else if c < self.channels() {
            Some(ChannelKind::Contact)
        } else {
            None
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn blocks_tile_the_frame() {
        let l = FeatureLayout::new(21, 4);
        assert_eq!(l.channels(), 4 + 21 * 12 + 4);
        let mut counts = [0usize; 7];
        for c in 0..l.channels() {
            let k = l.kind(c);
            assert!(k.is_some());
            if let Some(k) = k {
                counts[k as usize] += 1;
            }
        }
        assert_eq!(counts, [1, 2, 1, 63, 63, 126, 4]);
        assert_eq!(l.kind(l.channels()), None);
    }
}
