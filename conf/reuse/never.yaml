# Every cell trains again (a sweep still trains a cell listed twice in it once).
mode: never
