"""Pure numerics: no serial, no files, no printing, no clock. numpy in, frozen dataclasses out."""
