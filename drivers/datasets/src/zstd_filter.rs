//! The plain Zstandard HDF5 filter (registered id 32015, what `hdf5plugin.Zstd` writes and
//! VECtor's HDF5 converter uses). `hdf5-metno` ships Blosc and LZF but not this one, so we
//! register a decoder for it ourselves: each chunk is one zstd frame. Decode only: sdevo never
//! writes HDF5.

use std::ffi::{c_uint, c_void};

use hdf5_sys::h5::{H5allocate_memory, H5free_memory};
use hdf5_sys::h5z::{H5Z_CLASS_T_VERS, H5Z_FLAG_REVERSE, H5Z_class2_t, H5Z_filter_t, H5Zregister};

/// The registered id of the Zstandard filter.
pub const ZSTD_FILTER_ID: H5Z_filter_t = 32015;

const NAME: &[u8] = b"zstd (sdevo decoder)\0";

/// Largest chunk we accept to inflate when a frame does not state its size (1 GiB).
const MAX_UNKNOWN: usize = 1 << 30;

struct ClassPtr(H5Z_class2_t);
// SAFETY: the struct only holds a pointer to a static C string and function pointers.
unsafe impl Sync for ClassPtr {}

static CLASS: ClassPtr = ClassPtr(H5Z_class2_t {
    version: H5Z_CLASS_T_VERS as _,
    id: ZSTD_FILTER_ID,
    encoder_present: 0,
    decoder_present: 1,
    name: NAME.as_ptr().cast(),
    can_apply: None,
    set_local: None,
    filter: Some(filter),
});

/// Registers the decoder with the HDF5 library (call once, under the library lock).
pub(crate) fn register() {
    hdf5::sync::sync(|| unsafe {
        // A failure leaves the filter unavailable; `check_filters` then names it.
        H5Zregister((&CLASS.0 as *const H5Z_class2_t).cast());
    });
}

/// The HDF5 filter callback: returns the output size, 0 on failure (HDF5's convention).
unsafe extern "C" fn filter(
    flags: c_uint,
    _cd_nelmts: usize,
    _cd_values: *const c_uint,
    nbytes: usize,
    buf_size: *mut usize,
    buf: *mut *mut c_void,
) -> usize {
    // SAFETY: HDF5 hands us `*buf`, a block of `nbytes` input bytes allocated with its own
    // allocator, and takes back whatever `*buf` points at on success (size `*buf_size`).
    unsafe {
        if flags & H5Z_FLAG_REVERSE == 0 || buf.is_null() || (*buf).is_null() || nbytes == 0 {
            return 0; // no encoder
        }
        let src = std::slice::from_raw_parts((*buf).cast::<u8>(), nbytes);
        let known = match zstd_safe::get_frame_content_size(src) {
            Ok(Some(n)) => Some(n as usize),
            Ok(None) => None,
            Err(_) => return 0,
        };
        let mut cap = known.unwrap_or(nbytes.saturating_mul(4).max(1 << 16));
        loop {
            // Zeroed, so the slice below is initialised memory.
            let out = H5allocate_memory(cap.max(1), 1 as _);
            if out.is_null() {
                return 0;
            }
            let dst = std::slice::from_raw_parts_mut(out.cast::<u8>(), cap);
            match zstd_safe::decompress(dst, src) {
                Ok(n) => {
                    H5free_memory(*buf);
                    *buf = out;
                    *buf_size = cap;
                    return n;
                }
                Err(_) => {
                    H5free_memory(out);
                    if known.is_some() || cap >= MAX_UNKNOWN {
                        return 0;
                    }
                    cap = cap.saturating_mul(2).min(MAX_UNKNOWN);
                }
            }
        }
    }
}
