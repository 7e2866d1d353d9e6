/*
 * hal_mcp2515.c - the CAN link of the AVR build (-DTWSBR_LINK_KIND=1): an
 * MCP2515 controller on the hardware SPI (SCK D13, MISO D12, MOSI D11, CS D10),
 * 16 MHz crystal, 1 Mbit/s, standard identifiers, receive buffer 0 accepting
 * every frame (the protocol's receiver checks the identifiers).  Polled, like
 * the UART path; the frame mapping is the one of twsbr_proto (docs/protocol.md).
 */
#include <avr/io.h>

#include "twsbr_hal.h"

#define CS_LOW() (PORTB &= (uint8_t)~(1 << PB2))
#define CS_HIGH() (PORTB |= (uint8_t)(1 << PB2))

enum { MCP_RESET = 0xC0, MCP_READ = 0x03, MCP_WRITE = 0x02, MCP_BITMOD = 0x05, MCP_RTS_TX0 = 0x81,
       MCP_READ_RX0 = 0x90, MCP_LOAD_TX0 = 0x40, MCP_STATUS = 0xA0 };
enum { REG_CANCTRL = 0x0F, REG_CNF3 = 0x28, REG_CNF2 = 0x29, REG_CNF1 = 0x2A, REG_CANINTF = 0x2C,
       REG_RXB0CTRL = 0x60, REG_TXB0CTRL = 0x30 };

static uint8_t spi(uint8_t b)
{
    SPDR = b;
    while (!(SPSR & (1 << SPIF))) {
    }
    return SPDR;
}

static void mcp_write(uint8_t reg, uint8_t v)
{
    CS_LOW();
    spi(MCP_WRITE);
    spi(reg);
    spi(v);
    CS_HIGH();
}

static uint8_t mcp_read(uint8_t reg)
{
    uint8_t v;
    CS_LOW();
    spi(MCP_READ);
    spi(reg);
    v = spi(0);
    CS_HIGH();
    return v;
}

/* called from hal_init() of hal_avr.c when the CAN link is built in */
void hal_can_init(void);
void hal_can_init(void)
{
    volatile uint16_t wait;
    DDRB |= (uint8_t)((1 << PB2) | (1 << PB3) | (1 << PB5));
    CS_HIGH();
    SPCR = (uint8_t)((1 << SPE) | (1 << MSTR)); /* mode 0, F_CPU/4 = 4 MHz */
    SPSR = (uint8_t)(1 << SPI2X);              /* 8 MHz: the MCP2515 allows 10 */
    CS_LOW();
    spi(MCP_RESET);
    CS_HIGH();
    for (wait = 0; wait < 2000u; ++wait) { /* oscillator start-up after reset: > 128 OSC1 cycles */
    }
    mcp_write(REG_CANCTRL, 0x80);  /* configuration mode */
    mcp_write(REG_CNF1, 0x00);     /* 1 Mbit/s at 16 MHz: BRP = 0, SJW = 1 TQ */
    mcp_write(REG_CNF2, 0xD0);     /* BTLMODE, SAM, PHSEG1 = 3 TQ, PRSEG = 1 TQ */
    mcp_write(REG_CNF3, 0x82);     /* PHSEG2 = 3 TQ: 8 TQ per bit */
    mcp_write(REG_RXB0CTRL, 0x60); /* receive any message */
    mcp_write(REG_CANCTRL, 0x00);  /* normal mode */
}

uint8_t hal_can_read(uint16_t *id, uint8_t data[8], uint8_t *dlc)
{
    uint8_t sidh, sidl, n, i;
    if (!(mcp_read(REG_CANINTF) & 0x01u)) { /* RX0IF */
        return 0;
    }
    CS_LOW();
    spi(MCP_READ_RX0); /* SIDH SIDL EID8 EID0 DLC D0..D7; clears RX0IF when CS rises */
    sidh = spi(0);
    sidl = spi(0);
    spi(0);
    spi(0);
    n = (uint8_t)(spi(0) & 0x0Fu);
    if (n > 8u) {
        n = 8u;
    }
    for (i = 0; i < n; ++i) {
        data[i] = spi(0);
    }
    CS_HIGH();
    *id = (uint16_t)(((uint16_t)sidh << 3) | (sidl >> 5));
    *dlc = n;
    return 1;
}

void hal_can_write(uint16_t id, const uint8_t *data, uint8_t dlc)
{
    uint8_t i;
    while (mcp_read(REG_TXB0CTRL) & 0x08u) { /* TXREQ: the previous frame is still pending */
    }
    CS_LOW();
    spi(MCP_LOAD_TX0); /* SIDH SIDL EID8 EID0 DLC D0..D7 */
    spi((uint8_t)(id >> 3));
    spi((uint8_t)((id & 0x07u) << 5));
    spi(0);
    spi(0);
    spi(dlc);
    for (i = 0; i < dlc; ++i) {
        spi(data[i]);
    }
    CS_HIGH();
    CS_LOW();
    spi(MCP_RTS_TX0);
    CS_HIGH();
}
