/*
 * Pin assignment (README "Wiring" has the full table).
 *   P1.16..P1.20  BW of sonar modules 1..5 (held high: chained pulse mode)
 *   P1.21         chain RX strobe to module 1
 *   P0.16..P0.20  LM317 supply switches of modules 1..5: drive low = PNP on;
 *                 high-Z = off (the base pull-up to the emitter turns the PNP off;
 *                 the pins are 5 V tolerant, so the 4.3-5.5 V emitter never
 *                 back-feeds a driven 3.3 V output)
 */
#ifndef BOARD_PINS_H
#define BOARD_PINS_H

#define PIN_BW_SHIFT      16u                     /* IO1 */
#define PIN_BW_MASK       (0x1Fu << PIN_BW_SHIFT)
#define PIN_STROBE        (1u << 21)              /* IO1 */
#define PIN_SUPPLY_SHIFT  16u                     /* IO0 */
#define PIN_SUPPLY_MASK   (0x1Fu << PIN_SUPPLY_SHIFT)

#endif
