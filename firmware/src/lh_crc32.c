/* lh_crc32.c - zlib CRC-32, four bits at a time (a 64-byte table: small enough for the
 * board's flash budget, ~2x slower than a 1 KiB byte table; frames are short). */
#include "lh_crc32.h"

/* crc of each nibble value n, four shift/xor steps of the reflected polynomial 0xEDB88320 */
static const uint32_t lh_crc_nib[16] = {
    0x00000000u, 0x1DB71064u, 0x3B6E20C8u, 0x26D930ACu, 0x76DC4190u, 0x6B6B51F4u,
    0x4DB26158u, 0x5005713Cu, 0xEDB88320u, 0xF00F9344u, 0xD6D6A3E8u, 0xCB61B38Cu,
    0x9B64C2B0u, 0x86D3D2D4u, 0xA00AE278u, 0xBDBDF21Cu,
};

uint32_t lh_crc32(uint32_t crc, const void *data, size_t n)
{
    const uint8_t *p = (const uint8_t *)data;
    crc = ~crc;
    for (size_t i = 0; i < n; i++) {
        crc ^= p[i];
        crc = (crc >> 4) ^ lh_crc_nib[crc & 0x0Fu];
        crc = (crc >> 4) ^ lh_crc_nib[crc & 0x0Fu];
    }
    return ~crc;
}
