/* lh_crc32.h - IEEE 802.3 / zlib CRC-32 (reflected 0xEDB88320, init and xor-out 0xFFFFFFFF).
 * Check value: lh_crc32(0, "123456789", 9) == 0xCBF43926. */
#ifndef LH_CRC32_H
#define LH_CRC32_H

#include <stddef.h>
#include <stdint.h>

#ifdef __cplusplus
extern "C" {
#endif

/* Continue a CRC: pass 0 to start, pass the previous result to extend (zlib's crc32()). */
uint32_t lh_crc32(uint32_t crc, const void *data, size_t n);

#ifdef __cplusplus
}
#endif

#endif /* LH_CRC32_H */
