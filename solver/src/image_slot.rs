//! A view's image that the pipeline may let go of between the passes that read it.
//!
//! The pipeline reads a view's image three times: to sample stage 1's problem, to sample the subdivided
//! mesh's, and to make the view's outputs. Between the second and the third (the chromaticity, the robust
//! rounds: most of a run, and at full resolution its peak of memory) the samples hold the colours of every
//! covered pixel, and the image is not needed: 12 views of 24 Mpixel are 0.9 GB of 8-bit codes that would
//! otherwise stay resident. An [`ImageSlot`](crate::image_slot::ImageSlot) holds the stored image and the
//! caller's way to read it again (the solver reads no files), so the pipeline can
//! [`release`](crate::image_slot::ImageSlot::release) it once the view is sampled and
//! [`get`](crate::image_slot::ImageSlot::get) it back, read again, for the outputs.
//!
//! ```
//! use colmap_io::{Encoding, StoredImage};
//! use hlr_solver::image_slot::ImageSlot;
//!
//! let codes = vec![10u8, 20, 30, 40, 50, 60];
//! let make = move || StoredImage::from_codes8(2, 1, codes.clone(), Encoding::Srgb);
//! let slot = ImageSlot::new(make().unwrap(), move || make().ok_or_else(|| "bad size".to_string()));
//! let first = slot.get().unwrap().rgb(1);
//! slot.release();
//! assert!(!slot.is_held());
//! assert_eq!(slot.get().unwrap().rgb(1), first); // read again
//! assert!(slot.is_held());
//! ```

use std::sync::{Arc, Mutex, PoisonError};

use colmap_io::StoredImage;

use crate::samples::ViewImage;

/// How an [`ImageSlot`] reads its image again: the caller's closure (it opens the file the image came from).
pub type Reload = Box<dyn Fn() -> Result<StoredImage, String> + Send + Sync>;

/// A stored image the pipeline can release once sampled and have read again (see the module documentation).
pub struct ImageSlot {
    width: u32,
    height: u32,
    held: Mutex<Option<Arc<StoredImage>>>,
    reload: Reload,
}

impl std::fmt::Debug for ImageSlot {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("ImageSlot")
            .field("width", &self.width)
            .field("height", &self.height)
            .field("held", &self.is_held())
            .finish()
    }
}

impl ImageSlot {
    /// A slot holding `image`; `reload` reads the same image again after a [`release`](Self::release).
    pub fn new(
        image: StoredImage,
        reload: impl Fn() -> Result<StoredImage, String> + Send + Sync + 'static,
    ) -> Self {
        ImageSlot {
            width: image.width,
            height: image.height,
            held: Mutex::new(Some(Arc::new(image))),
            reload: Box::new(reload),
        }
    }

    /// A slot of a `width × height` image not read yet: the first [`get`](Self::get) reads it with `read`
    /// (which must give that size, as after a [`release`](Self::release)).
    pub fn unread(
        width: u32,
        height: u32,
        read: impl Fn() -> Result<StoredImage, String> + Send + Sync + 'static,
    ) -> Self {
        ImageSlot {
            width,
            height,
            held: Mutex::new(None),
            reload: Box::new(read),
        }
    }

    /// Width in pixels.
    pub fn width(&self) -> u32 {
        self.width
    }

    /// Height in pixels.
    pub fn height(&self) -> u32 {
        self.height
    }

    /// The image: the one held, or read again (and then held until the next release). An image read again
    /// must have the size the first had: a file changed during the run is an error, not a silent mix.
    pub fn get(&self) -> Result<Arc<StoredImage>, String> {
        let mut held = self.held.lock().unwrap_or_else(PoisonError::into_inner);
        if let Some(image) = held.as_ref() {
            return Ok(Arc::clone(image));
        }
        let image = (self.reload)()?;
        if (image.width, image.height) != (self.width, self.height) {
            return Err(format!(
                "read, the image is {}x{}; it was {}x{} when the run began",
                image.width, image.height, self.width, self.height
            ));
        }
        let image = Arc::new(image);
        *held = Some(Arc::clone(&image));
        Ok(image)
    }

    /// Lets the image go (its memory is freed once no [`get`](Self::get) result is alive).
    pub fn release(&self) {
        *self.held.lock().unwrap_or_else(PoisonError::into_inner) = None;
    }

    /// Whether the image is held (not released, or read again since).
    pub fn is_held(&self) -> bool {
        self.held
            .lock()
            .unwrap_or_else(PoisonError::into_inner)
            .is_some()
    }
}

/// Where the pipeline finds a view's image: lent for the whole run, or in a slot it may release.
#[derive(Debug, Clone, Copy)]
pub enum ViewSource<'a> {
    /// An image the caller keeps for the whole run.
    Image(ViewImage<'a>),
    /// A stored image the pipeline releases once the view is sampled for the last time.
    Slot(&'a ImageSlot),
}

impl<'a, T: Into<ViewImage<'a>>> From<T> for ViewSource<'a> {
    fn from(image: T) -> Self {
        ViewSource::Image(image.into())
    }
}

impl<'a> From<&'a ImageSlot> for ViewSource<'a> {
    fn from(slot: &'a ImageSlot) -> Self {
        ViewSource::Slot(slot)
    }
}

impl<'a> ViewSource<'a> {
    /// Width in pixels.
    pub fn width(&self) -> u32 {
        match self {
            ViewSource::Image(i) => i.width(),
            ViewSource::Slot(s) => s.width(),
        }
    }

    /// Height in pixels.
    pub fn height(&self) -> u32 {
        match self {
            ViewSource::Image(i) => i.height(),
            ViewSource::Slot(s) => s.height(),
        }
    }

    /// The image, held for as long as the result lives (read again where the slot was released).
    pub fn hold(&self) -> Result<HeldImage<'a>, String> {
        match *self {
            ViewSource::Image(i) => Ok(HeldImage::Lent(i)),
            ViewSource::Slot(s) => s.get().map(HeldImage::Shared),
        }
    }

    /// Lets a slot's image go (nothing for a lent image).
    pub fn release(&self) {
        if let ViewSource::Slot(s) = self {
            s.release();
        }
    }
}

/// A view's image while the pipeline reads it.
#[derive(Debug, Clone)]
pub enum HeldImage<'a> {
    /// The caller's image.
    Lent(ViewImage<'a>),
    /// A slot's image.
    Shared(Arc<StoredImage>),
}

impl HeldImage<'_> {
    /// The image to read.
    pub fn view(&self) -> ViewImage<'_> {
        match self {
            HeldImage::Lent(i) => *i,
            HeldImage::Shared(i) => ViewImage::Stored(i),
        }
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)] // tests may unwrap (project rule)
mod tests {
    use super::*;
    use colmap_io::Encoding;
    use std::sync::atomic::{AtomicUsize, Ordering};

    fn codes(w: u32, h: u32, seed: u8) -> Vec<u8> {
        (0..3 * w * h)
            .map(|i| (i as u8).wrapping_mul(7) ^ seed)
            .collect()
    }

    #[test]
    fn a_released_slot_reads_its_image_again_once_and_keeps_it() {
        let reads = Arc::new(AtomicUsize::new(0));
        let counter = Arc::clone(&reads);
        let first = StoredImage::from_codes8(4, 3, codes(4, 3, 1), Encoding::Srgb).unwrap();
        let slot = ImageSlot::new(first.clone(), move || {
            counter.fetch_add(1, Ordering::SeqCst);
            StoredImage::from_codes8(4, 3, codes(4, 3, 1), Encoding::Srgb)
                .ok_or_else(|| "size".to_string())
        });
        assert_eq!(*slot.get().unwrap(), first);
        assert_eq!(
            reads.load(Ordering::SeqCst),
            0,
            "a held image is not read again"
        );
        let kept = slot.get().unwrap();
        slot.release();
        assert!(!slot.is_held());
        // A result taken before the release stays valid.
        assert_eq!(*kept, first);
        assert_eq!(*slot.get().unwrap(), first);
        assert_eq!(*slot.get().unwrap(), first);
        assert_eq!(
            reads.load(Ordering::SeqCst),
            1,
            "read again once, then held"
        );
        let source = ViewSource::from(&slot);
        assert_eq!((source.width(), source.height()), (4, 3));
        source.release();
        assert_eq!(source.hold().unwrap().view().rgb(5), first.rgb(5));
        assert_eq!(reads.load(Ordering::SeqCst), 2);
    }

    #[test]
    fn an_unread_slot_reads_its_image_at_the_first_get_only() {
        let reads = Arc::new(AtomicUsize::new(0));
        let counter = Arc::clone(&reads);
        let slot = ImageSlot::unread(4, 3, move || {
            counter.fetch_add(1, Ordering::SeqCst);
            StoredImage::from_codes8(4, 3, codes(4, 3, 5), Encoding::Srgb)
                .ok_or_else(|| "size".to_string())
        });
        assert!(!slot.is_held());
        assert_eq!((slot.width(), slot.height()), (4, 3));
        assert_eq!(
            reads.load(Ordering::SeqCst),
            0,
            "nothing is read before it is asked for"
        );
        let image = slot.get().unwrap();
        assert_eq!(image.rgb(0), slot.get().unwrap().rgb(0));
        assert!(slot.is_held());
        assert_eq!(reads.load(Ordering::SeqCst), 1);
        // A file whose pixels disagree with the size its header gave is an error.
        let lying = ImageSlot::unread(5, 3, || {
            StoredImage::from_codes8(4, 3, codes(4, 3, 5), Encoding::Srgb)
                .ok_or_else(|| "size".to_string())
        });
        let err = lying.get().unwrap_err();
        assert!(err.contains("4x3") && err.contains("5x3"), "{err}");
    }

    #[test]
    fn an_image_of_another_size_read_again_is_an_error() {
        let slot = ImageSlot::new(
            StoredImage::from_codes8(4, 3, codes(4, 3, 2), Encoding::Srgb).unwrap(),
            || {
                StoredImage::from_codes8(3, 4, codes(3, 4, 2), Encoding::Srgb)
                    .ok_or_else(|| "size".to_string())
            },
        );
        slot.release();
        let err = slot.get().unwrap_err();
        assert!(err.contains("3x4") && err.contains("4x3"), "{err}");
        let failing = ImageSlot::new(
            StoredImage::from_codes8(1, 1, vec![1, 2, 3], Encoding::Srgb).unwrap(),
            || Err("cam01.png: file vanished".to_string()),
        );
        failing.release();
        assert_eq!(failing.get().unwrap_err(), "cam01.png: file vanished");
        // A lent image is never released.
        let image = StoredImage::from_codes8(1, 1, vec![9, 8, 7], Encoding::Srgb).unwrap();
        let lent = ViewSource::from(&image);
        lent.release();
        assert_eq!(lent.hold().unwrap().view().rgb(0), image.rgb(0));
    }
}
