/*
 * twsbr_port.h - the few things that differ between targets at compile time.
 * Constant tables live in flash on AVR (RAM is 2 KB there and the firmware's
 * budget is 256 B), in ordinary const memory elsewhere.
 */
#ifndef TWSBR_PORT_H
#define TWSBR_PORT_H

#include <stdint.h>

#if defined(__AVR__)
#include <avr/pgmspace.h>
#define TWSBR_ROM PROGMEM
#define TWSBR_ROM_U16(p) ((uint16_t)pgm_read_word(p))
#define TWSBR_ROM_U8(p) ((uint8_t)pgm_read_byte(p))
#else
#define TWSBR_ROM
#define TWSBR_ROM_U16(p) (*(p))
#define TWSBR_ROM_U8(p) (*(p))
#endif

#endif /* TWSBR_PORT_H */
