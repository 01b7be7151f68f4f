"""How the populations are stored: float32, or 16 bits per population with float32 arithmetic.

Every fluid kernel stores the deviations from the rest weights, d_i = f_i - w_i (kernels.lattice), and computes in
float32 whatever the storage; only the loads and stores below change. A storage format is a compile-time choice of
the kernel factories (kernels.lbm, kernels.ibm): "fp32" compiles the plain float32 loads and stores, so a scene
that does not ask for 16 bits runs exactly the kernel it ran before.

    "fp32"   float32 d_i.
    "fp16s"  IEEE 754 binary16 of d_i * 2^15 (FP16S_SCALE): 10 stored mantissa bits, so neighbouring codes are
             2^-10 |d_i| apart (rounded to nearest: within 2^-11 |d_i|). Normal for 2^-29 (1.9e-9) <= |d_i| < 2,
             with a step of 2^-39 below; |d_i| >= 2 overflows to inf, which the stability checks see as a
             non-finite node.
    "fp16c"  a 16-bit code of our own: 1 sign bit, 4 exponent bits, 11 mantissa bits (one more than binary16: codes
             2^-11 |d_i| apart). Normal for 2^-16 (1.5e-5) <= |d_i| < 1/2; below 2^-16 it counts steps of 2^-27
             (7.5e-9); it saturates at the largest code (0.49994, sign kept), since there is no inf. It holds where
             the deviations stay well inside (1e-5, 0.5): at very low Mach the velocity part of the small
             populations falls into the steps (warpfibre.setup.derive warns).

How they round. The fused step stores its post-collision populations with stochastic rounding: up or down to the
two neighbouring codes with probabilities that make the stored value exact on average (a random word per population,
make_dithered_store). Rounding to nearest would be biased where a population changes by less than half a code per
step, which is the viscous decay of any well-resolved flow (relative change nu k^2 per step): in a 128^2
Taylor-Green vortex, to nearest, fp16s decays 1.2 % too slowly and fp16c 0.3 %. Initial states, the equilibrium
shift of the acoustic projection and host conversions (encode) round to nearest, ties to even (binary16: the
hardware conversion, cvt.rn.f16.f32 on CUDA, the C conversion on the CPU).

The codes, bit for bit, have a NumPy reference (encode, encode_dithered, decode below) that the host uses to read
stored populations (checkpoints, wall layers) and that the tests compare the kernels with.
"""

import numpy as np
import warp as wp

STORAGES = ("fp32", "fp16s", "fp16c")

#: fp16s stores d * FP16S_SCALE: 2^15 puts the largest binary16 (65504) at |d| = 2 and its smallest normal at 2^-29.
FP16S_SCALE = 32768.0
#: fp16c: exponent field E = (float32 exponent field) - FP16C_EXPONENT_OFFSET, E = 1 .. 15 for 2^-16 <= |d| < 1/2.
FP16C_EXPONENT_OFFSET = 110
#: fp16c codes below 2^11 (E = 0) count steps of 2^-FP16C_STEP_EXPONENT = 2^-27 (continuing the normal spacing).
FP16C_STEP_EXPONENT = 27
FP16C_STEPS_PER_UNIT = float(2 ** FP16C_STEP_EXPONENT)
FP16C_STEP = 1.0 / FP16C_STEPS_PER_UNIT
FP16C_SMALLEST_NORMAL_BITS = (FP16C_EXPONENT_OFFSET + 1) << 23
FP16C_SMALLEST_NORMAL = 2.0 ** (FP16C_EXPONENT_OFFSET + 1 - 127)
FP16C_OFFSET_CODE = FP16C_EXPONENT_OFFSET << 11
FP16C_LARGEST = 0x7FFF
FP16S_INVERSE_SCALE = 1.0 / FP16S_SCALE
#: binary16: float32 exponent field of its smallest normal (2^-14), and the code offset of the exponent (bias 15)
HALF_SMALLEST_NORMAL_BITS = (127 - 14) << 23
HALF_SMALLEST_NORMAL = 2.0 ** -14
HALF_OFFSET_CODE = (127 - 15) << 10
HALF_INFINITY = 0x7C00

#: Bytes of one stored population.
BYTES_PER_POPULATION = {"fp32": 4, "fp16s": 2, "fp16c": 2}


def check_storage(storage: str) -> str:
    if storage not in STORAGES:
        raise ValueError(f"storage = {storage!r}: must be one of {', '.join(STORAGES)}")
    return storage


def population_dtype(storage: str):
    """The Warp dtype of a stored population."""
    return {"fp32": wp.float32, "fp16s": wp.float16, "fp16c": wp.uint16}[check_storage(storage)]


def numpy_dtype(storage: str):
    return {"fp32": np.float32, "fp16s": np.float16, "fp16c": np.uint16}[check_storage(storage)]


# Bit casts: CUDA's intrinsics (register moves), a union on the CPU.
@wp.func_native("""
#if defined(__CUDA_ARCH__)
return wp::uint32(__float_as_uint(x));
#else
union { float f; unsigned int u; } c; c.f = x; return wp::uint32(c.u);
#endif
""")
def float_bits(x: wp.float32) -> wp.uint32: ...


@wp.func_native("""
#if defined(__CUDA_ARCH__)
return __uint_as_float((unsigned int)(u));
#else
union { float f; unsigned int u; } c; c.u = (unsigned int)(u); return c.f;
#endif
""")
def bits_float(u: wp.uint32) -> wp.float32: ...


@wp.func_native("wp::half h; h.u = (unsigned short)(code); return h;")
def half_from_bits(code: wp.uint32) -> wp.float16: ...


# The encoders and the decoder select between their normal and small branches (wp.where) instead of branching, so
# that the 19 populations of a node compile to straight-line code.


@wp.func
def fp16c_encode(x: float):
    bits = float_bits(x)
    sign = (bits >> wp.uint32(16)) & wp.uint32(0x8000)
    magnitude = bits & wp.uint32(0x7FFFFFFF)
    # normal: drop 12 mantissa bits, ties to even; a carry moves into the exponent as it should
    rounded = magnitude + wp.uint32(0x7FF) + ((magnitude >> wp.uint32(12)) & wp.uint32(1))
    normal = wp.min((rounded >> wp.uint32(12)) - wp.uint32(FP16C_OFFSET_CODE), wp.uint32(FP16C_LARGEST))
    # small: exact scaling by a power of two, then ties to even; 2^11 is the smallest normal's code, as it should be
    fine = wp.min(wp.abs(x), float(FP16C_SMALLEST_NORMAL))
    small = wp.uint32(wp.rint(fine * float(FP16C_STEPS_PER_UNIT)))
    return wp.uint16(wp.where(magnitude >= wp.uint32(FP16C_SMALLEST_NORMAL_BITS), normal, small) | sign)


@wp.func
def fp16c_decode(c: wp.uint16):
    code = wp.uint32(c)
    sign = (code & wp.uint32(0x8000)) << wp.uint32(16)
    magnitude = code & wp.uint32(0x7FFF)
    normal = (magnitude + wp.uint32(FP16C_OFFSET_CODE)) << wp.uint32(12)
    # small: the float 2^-16 + magnitude 2^-27 (exact: the code in the mantissa of the smallest normal), less 2^-16
    # (exact); integer and add instructions only, where a conversion of the code to float would take a slow one
    small = bits_float((magnitude << wp.uint32(12)) + wp.uint32(FP16C_SMALLEST_NORMAL_BITS)) \
        - float(FP16C_SMALLEST_NORMAL)
    unsigned = wp.where(magnitude >= wp.uint32(1 << 11), bits_float(normal), small)
    return bits_float(float_bits(unsigned) | sign)


@wp.func
def code_dithered(x: float, r: wp.uint32, dropped: wp.uint32, offset_code: wp.uint32, largest: wp.uint32,
                  smallest_normal_bits: wp.uint32, smallest_normal: float, mantissa_codes: wp.uint32):
    """The 16-bit code of x rounded stochastically with the random word r, for a format that keeps the float32
    exponent less offset_code >> (23 - dropped) and 23 - dropped mantissa bits (mantissa_codes = 2^(23 - dropped)):
    the dropped bits plus as many of r's top bits carry into the kept ones with probability (dropped bits) /
    2^dropped, saturating at `largest`. (The top bits: the words come from an LCG, dither_words, whose low bits are
    poor.) Below the format's smallest normal s, the same carry acts on the bits of |x| + s, the float whose mantissa
    holds |x| in units of s 2^-23: the format's fixed step 1 / steps_per_unit = s 2^-(23 - dropped) dithered, after
    the float32 add has rounded |x| to nearest at 2^-dropped of that step. Integer and add instructions only: the
    conversions to and from float that a scaled floor would take run at a quarter of their rate on a GPU."""
    bits = float_bits(x)
    sign = (bits >> wp.uint32(16)) & wp.uint32(0x8000)
    magnitude = bits & wp.uint32(0x7FFFFFFF)
    is_normal = magnitude >= smallest_normal_bits
    aligned = wp.where(is_normal, magnitude, float_bits(wp.abs(x) + smallest_normal))
    lower = wp.where(is_normal, offset_code, offset_code + mantissa_codes)
    return wp.min(((aligned + (r >> (wp.uint32(32) - dropped))) >> dropped) - lower, largest) | sign


@wp.func
def fp16s_encode_dithered(d: float, r: wp.uint32):
    """binary16 of d * 2^15 rounded stochastically with the random word r (13 dropped bits; past the largest finite
    value: inf)."""
    return half_from_bits(code_dithered(d * float(FP16S_SCALE), r, wp.uint32(13), wp.uint32(HALF_OFFSET_CODE),
                                        wp.uint32(HALF_INFINITY), wp.uint32(HALF_SMALLEST_NORMAL_BITS),
                                        float(HALF_SMALLEST_NORMAL), wp.uint32(1 << 10)))


@wp.func
def fp16c_encode_dithered(d: float, r: wp.uint32):
    """fp16c of d rounded stochastically with the random word r (12 dropped bits; saturating)."""
    return wp.uint16(code_dithered(d, r, wp.uint32(12), wp.uint32(FP16C_OFFSET_CODE), wp.uint32(FP16C_LARGEST),
                                   wp.uint32(FP16C_SMALLEST_NORMAL_BITS), float(FP16C_SMALLEST_NORMAL),
                                   wp.uint32(1 << 11)))


# The hash's and the LCG's constants as uint32 (as int literals, those past 2^31 would compile as int32)
_GOLDEN = wp.constant(wp.uint32(0x9E3779B9))
_LCG_MULTIPLIER = wp.constant(wp.uint32(747796405))
_LCG_INCREMENT = wp.constant(wp.uint32(2891336453))
_PCG_OUTPUT = wp.constant(wp.uint32(277803737))


@wp.func
def dither_words(seed: int, node: int):
    """The first random word of a node's stream for one step: a PCG hash (Jarzynski & Olano 2020) of the step's seed
    and the node. The node's next words: next_dither_word, one multiply-add each, whose top bits the stores use."""
    state = wp.uint32(seed) * _GOLDEN + wp.uint32(node)
    state = state * _LCG_MULTIPLIER + _LCG_INCREMENT
    word = ((state >> ((state >> wp.uint32(28)) + wp.uint32(4))) ^ state) * _PCG_OUTPUT
    return (word >> wp.uint32(22)) ^ word


@wp.func
def next_dither_word(word: wp.uint32):
    """A 32-bit LCG step (the multiplier and increment of PCG's state update)."""
    return word * _LCG_MULTIPLIER + _LCG_INCREMENT


def rounds_stochastically(storage: str) -> bool:
    """Whether the fused step stores this format with stochastic rounding (every 16-bit format)."""
    return check_storage(storage) != "fp32"


def make_dithered_store(storage: str):
    """store(a, i, x, y, z, d, r): the fused step's store, stochastically rounded with the random word r (uint32) for
    a 16-bit format; for fp32 the plain store, r unused (the caller draws no random words: rounds_stochastically)."""
    populations = wp.array4d(dtype=population_dtype(storage))
    if storage == "fp32":
        @wp.func
        def store(a: populations, i: int, x: int, y: int, z: int, d: float, r: wp.uint32):
            a[i, x, y, z] = d
    elif storage == "fp16s":
        @wp.func
        def store(a: populations, i: int, x: int, y: int, z: int, d: float, r: wp.uint32):
            a[i, x, y, z] = fp16s_encode_dithered(d, r)
    else:
        @wp.func
        def store(a: populations, i: int, x: int, y: int, z: int, d: float, r: wp.uint32):
            a[i, x, y, z] = fp16c_encode_dithered(d, r)
    return store


def make_population_access(storage: str):
    """(load, store) wp.funcs for one storage format:

        load(a, i, x, y, z) -> float32 d_i of population i at node (x, y, z) (x counts over the batch's scenes)
        store(a, i, x, y, z, d)

    a: wp.array4d of population_dtype(storage), shaped (Q, B*nx, ny, nz)."""
    populations = wp.array4d(dtype=population_dtype(storage))

    if storage == "fp32":
        @wp.func
        def load(a: populations, i: int, x: int, y: int, z: int):
            return a[i, x, y, z]

        @wp.func
        def store(a: populations, i: int, x: int, y: int, z: int, d: float):
            a[i, x, y, z] = d
    elif storage == "fp16s":
        @wp.func
        def load(a: populations, i: int, x: int, y: int, z: int):
            return float(a[i, x, y, z]) * float(FP16S_INVERSE_SCALE)

        @wp.func
        def store(a: populations, i: int, x: int, y: int, z: int, d: float):
            a[i, x, y, z] = wp.float16(d * float(FP16S_SCALE))
    else:
        @wp.func
        def load(a: populations, i: int, x: int, y: int, z: int):
            return fp16c_decode(a[i, x, y, z])

        @wp.func
        def store(a: populations, i: int, x: int, y: int, z: int, d: float):
            a[i, x, y, z] = fp16c_encode(d)

    return load, store


# ---------------------------------------------------------------------------------------------------------------
# The NumPy reference of the codes (host reads of stored populations, and the tests).


def encode(d: np.ndarray, storage: str) -> np.ndarray:
    """Stored form of float32 deviations d (any shape), bit for bit what the kernels store."""
    d = np.asarray(d, np.float32)
    if check_storage(storage) == "fp32":
        return d.copy()
    if storage == "fp16s":
        with np.errstate(over="ignore"):
            return (d * np.float32(FP16S_SCALE)).astype(np.float16)  # NumPy rounds to nearest, ties to even
    bits = d.view(np.uint32)
    sign = ((bits >> 16) & 0x8000).astype(np.uint32)
    magnitude = bits & np.uint32(0x7FFFFFFF)
    rounded = magnitude + np.uint32(0x7FF) + ((magnitude >> 12) & np.uint32(1))
    normal = np.minimum((rounded >> 12).astype(np.int64) - (FP16C_EXPONENT_OFFSET << 11), FP16C_LARGEST)
    small = np.rint(np.where(magnitude < FP16C_SMALLEST_NORMAL_BITS, np.abs(d), 0.0) * np.float32(FP16C_STEPS_PER_UNIT))
    small = small.astype(np.int64)
    code = np.where(magnitude >= np.uint32((FP16C_EXPONENT_OFFSET + 1) << 23), normal, small)
    return (code.astype(np.uint32) | sign).astype(np.uint16)


def encode_dithered(d: np.ndarray, r: np.ndarray, storage: str) -> np.ndarray:
    """Stored form of float32 deviations d rounded stochastically with the random words r (uint32, d's shape), bit for
    bit what make_dithered_store stores."""
    d = np.asarray(d, np.float32)
    r = np.asarray(r, np.uint32)
    if check_storage(storage) == "fp32":
        return d.copy()
    half = storage == "fp16s"
    x = d * np.float32(FP16S_SCALE) if half else d
    bits = x.view(np.uint32)
    sign = ((bits >> 16) & 0x8000).astype(np.uint32)
    magnitude = bits & np.uint32(0x7FFFFFFF)
    dropped = 13 if half else 12
    offset, largest = (HALF_OFFSET_CODE, HALF_INFINITY) if half else (FP16C_OFFSET_CODE, FP16C_LARGEST)
    threshold = HALF_SMALLEST_NORMAL_BITS if half else FP16C_SMALLEST_NORMAL_BITS
    smallest_normal = np.float32(HALF_SMALLEST_NORMAL if half else FP16C_SMALLEST_NORMAL)
    is_normal = magnitude >= threshold
    with np.errstate(over="ignore"):
        aligned = np.where(is_normal, magnitude, (np.abs(x) + smallest_normal).astype(np.float32).view(np.uint32))
    lower = np.where(is_normal, offset, offset + (1 << (23 - dropped)))
    carried = (aligned.astype(np.int64) + (r >> (32 - dropped))) >> dropped
    code = (np.minimum(carried - lower, largest).astype(np.uint32) | sign).astype(np.uint16)
    return code.view(np.float16) if half else code


def decode(stored: np.ndarray, storage: str) -> np.ndarray:
    """float32 deviations from their stored form (the inverse of encode up to its rounding)."""
    stored = np.asarray(stored)
    if check_storage(storage) == "fp32":
        return stored.astype(np.float32)
    if storage == "fp16s":
        return stored.astype(np.float32) * np.float32(1.0 / FP16S_SCALE)
    code = stored.astype(np.uint32)
    sign = (code & 0x8000) << 16
    magnitude = code & np.uint32(0x7FFF)
    normal = (((magnitude + np.uint32(FP16C_EXPONENT_OFFSET << 11)) << 12) | sign).astype(np.uint32).view(np.float32)
    small = magnitude.astype(np.float32) * np.float32(FP16C_STEP)  # exact, as the kernel's
    small = np.where(sign != 0, -small, small)
    return np.where(magnitude >= (1 << 11), normal, small).astype(np.float32)


def storage_of_dtype(dtype) -> str:
    """The storage format whose populations have NumPy dtype `dtype` (how a checkpoint's populations were stored)."""
    for storage in STORAGES:
        if np.dtype(numpy_dtype(storage)) == np.dtype(dtype):
            return storage
    raise ValueError(f"populations of dtype {np.dtype(dtype)} are not stored populations "
                     f"(float32, float16 or uint16: {', '.join(STORAGES)})")
