"""Static files of the teaching page (a package so the wheel ships them as package data)."""
