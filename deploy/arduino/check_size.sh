#!/bin/sh
# Prints the firmware's flash and RAM use and fails if it exceeds the Nano's budgets:
# 30 720 B of flash (32 KB less the 2 KB bootloader, boards.txt nano.upload.maximum_size) and
# 2048 B of RAM, of which at least 512 B must be left for the stack (static data = .data + .bss).
set -eu
elf="$1"
set -- $(avr-size -A "$elf" | awk '$1==".text"{t=$2} $1==".data"{d=$2} $1==".bss"{b=$2} $1==".noinit"{n=$2}
                                  END{print t+d, d+b+n}')
flash=$1 ram=$2
stack=$((2048 - ram))
echo "firmware $elf: flash $flash / 30720 B ($((flash * 100 / 30720)) %), RAM $ram / 2048 B static, $stack B left for the stack (>= 512 required)"
if [ "$flash" -gt 30720 ]; then echo "firmware: flash over budget" >&2; exit 1; fi
if [ "$stack" -lt 512 ]; then echo "firmware: less than 512 B of RAM left for the stack" >&2; exit 1; fi
