/* Version of this firmware, reported by HELLO (the protocol's own numbers are in protocol.h). */
#ifndef TP_VERSION_H
#define TP_VERSION_H

#define TP_FW_MAJOR 1u
#define TP_FW_MINOR 0u

#endif
